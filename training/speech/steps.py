"""The `speech` step: the audio-driven sequence model of one subject (paper Sec. 4.2, App. B)."""

from __future__ import annotations

from pathlib import Path

from gsdata.layout import Layout
from gsdata.step import Item, RunContext, Step
from training.config import TrainConfig
from training.speech.paths import AVATAR_FILES, MODEL_DIR, avatar_dir, export_folder


class Speech(Step):
    name = "speech"
    help = "the audio-driven speech model of a subject: wav2vec2 features -> lip / wrinkle / expression -> vertices"
    version = "2"
    axes = ("subject",)
    config = TrainConfig
    after = ("track", "track-supplied", "split", "flame-model", "track-export", "avatar")

    reads = ("speech",)

    def inputs(self, layout: Layout, item: Item, params: TrainConfig) -> list[Path]:
        s = item.subject
        # step (b) renders through the trained avatar, on its export's frames, where there is one (this step is
        # planned once the avatar has settled): retraining it retrains this
        avatar = [export_folder(layout, s), *(avatar_dir(layout, s) / name for name in AVATAR_FILES)]
        paths = [layout.flame_model_dir, layout.splits_file(s), *(p for p in avatar if p.exists())]
        for q in layout.sequences(s):
            paths += [layout.sequence_meta(s, q), layout.tracking_npz(s, q), layout.audio_speech(s, q),
                      layout.images_root(s, q, params.speech.data.wrinkle_downscale)]
        return paths

    def outputs(self, layout: Layout, item: Item, params: TrainConfig) -> list[Path]:
        return [layout.training_dir(item.subject, MODEL_DIR)]

    def run(self, ctx: RunContext) -> None:
        from training.speech.run import train_subject

        train_subject(ctx)


SPEECH_STEPS = (Speech(),)

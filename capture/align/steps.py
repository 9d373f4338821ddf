"""The align and split steps of the DAG."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from capture.align.config import AlignConfig
from gsdata import schema
from gsdata.layout import Layout
from gsdata.records.sequence import SequenceMeta, read_sequence_meta
from gsdata.registry import Stage
from gsdata.step import Item, RunContext, Step

if TYPE_CHECKING:
    import numpy as np



class SpeechFileError(ValueError):
    """A sequence's speech file is not mono audio at ALIGN_RATE Hz or more."""


def read_speech(path: Path) -> tuple[np.ndarray, int]:
    """(N,) float32 samples of a mono WAV file at ALIGN_RATE Hz (higher rates are resampled)
    and that rate. Refuses other channel counts, lower rates and empty files, naming the file."""
    from capture.align.take import ALIGN_RATE, to_align_rate
    from gsdata.media.wav import WavFormatError, read_audio

    try:
        audio = read_audio(path)
    except WavFormatError as error:
        raise SpeechFileError(str(error)) from error
    rate, data = audio.sample_rate, audio.channels
    if len(data) != 1:
        raise SpeechFileError(f"{path}: expected mono speech audio, got {len(data)} channels")
    data = data[0]
    if rate < ALIGN_RATE:
        raise SpeechFileError(f"{path}: speech audio is {rate} Hz, expected at least {ALIGN_RATE} Hz "
                              f"(the aligners' acoustic models need the band up to {ALIGN_RATE // 2} Hz)")
    return to_align_rate(data, int(rate)), ALIGN_RATE


def alignment_document(layout: Layout, item: Item, meta: SequenceMeta, result, config: AlignConfig,
                       duration_s: float) -> dict:
    """The alignment.json body of one take."""
    from capture.align.take import frame_range

    a = result.alignment
    onset, offset = result.onset_s, result.offset_s
    first, last = frame_range(onset, offset, config.pad_s, meta.fps, meta.n_frames,
                              meta.sync.offset_s if meta.sync else 0.0, meta.sync.drift_ppm if meta.sync else 0.0)
    return {
        "subject": item.subject, "sequence": item.sequence, "prompt_id": meta.prompt_id,
        "text": meta.text or "", "method": a.method if a else "none",
        "phone_set": ("arpabet" if a.method == "pocketsphinx" else "espeak") if a else "none",
        "words": [w.to_json() for w in a.words] if a else [],
        "phones": [p.to_json() for p in a.phones] if a else [],
        "speech": [{"start_s": round(s.start_s, 4), "end_s": round(s.end_s, 4)} for s in result.speech],
        "speech_onset_s": round(max(min(onset, duration_s), 0.0), 4),
        "speech_offset_s": round(max(min(offset, duration_s), 0.0), 4),
        "pad_s": config.pad_s, "frame_range": [first, last],
        "mismatch": result.verdict.to_json(), "notes": list(result.notes),
    }


class Align(Step):
    name = "align"
    help = "voice activity, word and phone alignment of the prompt, mismatch verdict, trimmed frame range"
    version = "2"
    """Bump when this step's outputs change for the same inputs and params."""
    axes = ("subject", "sequence")
    config = AlignConfig
    after = ("ingest-sequence",)

    def inputs(self, layout: Layout, item: Item, params: AlignConfig) -> list[Path]:
        return [layout.sequence_meta(item.subject, item.sequence), layout.audio_speech(item.subject, item.sequence)]

    def outputs(self, layout: Layout, item: Item, params: AlignConfig) -> list[Path]:
        return [layout.alignment_file(item.subject, item.sequence), layout.textgrid_file(item.subject, item.sequence)]

    def run(self, ctx: RunContext) -> None:
        import time

        from capture.align.alignment import Interval
        from capture.align.take import align_text
        from capture.align.textgrid import textgrid

        layout, item, config = ctx.layout, ctx.item, ctx.params
        meta_path = layout.sequence_meta(item.subject, item.sequence)
        meta = read_sequence_meta(layout, item.subject, item.sequence)
        if not meta.text:
            raise ValueError(f"{meta_path}: sequence {item.sequence} has no prompt text to align")
        samples, rate = read_speech(layout.audio_speech(item.subject, item.sequence))
        started = time.perf_counter()
        result = align_text(samples, rate, meta.text, config)
        seconds = time.perf_counter() - started
        duration = samples.size / rate
        doc = alignment_document(layout, item, meta, result, config, duration)
        schema.write(ctx.out(layout.alignment_file(item.subject, item.sequence)), "alignment", doc, fsync=False)
        a = result.alignment
        speech = tuple(Interval("speech", s.start_s, s.end_s) for s in result.speech)
        tiers = {"words": a.words if a else (), "phones": a.phones if a else (), "speech": speech}
        ctx.out(layout.textgrid_file(item.subject, item.sequence)).write_text(textgrid(tiers, duration))
        warnings = [f"sequence {item.sequence}: speech is not its prompt {meta.prompt_id} "
                    f"(score {result.verdict.score:.2f}: {result.verdict.reason})"] if result.verdict.flagged else []
        warnings += [f"sequence {item.sequence}: {n}" for n in result.notes if a is not None]
        ctx.report(metrics={"words": len(a.words) if a else 0,
                            "pocketsphinx": bool(a and a.method == "pocketsphinx"),
                            "mismatch_flagged": result.verdict.flagged,
                            "mismatch_score": doc["mismatch"]["score"],
                            "speech_onset_s": doc["speech_onset_s"], "speech_offset_s": doc["speech_offset_s"],
                            "frame_first": doc["frame_range"][0], "frame_last": doc["frame_range"][1],
                            "real_time_factor": seconds / max(duration, 1e-9)},
                   warnings=warnings, details={"method": doc["method"], "mismatch": doc["mismatch"]})


STEPS = (Align(),)

STAGE = Stage(description="Align each take's TIMIT prompt at word and phone level (pocketsphinx, or "
              "espeak-ng + DTW), trim to the speech, flag takes that are not their prompt.",
              config=AlignConfig, steps=STEPS)

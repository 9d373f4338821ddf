"""Ingesting one sequence: sync, frames of every camera, audio, meta.json and its manifest.

Dataset frame k is camera trigger k of the take, for every camera: a frame a camera lost has
no image and is invalid in meta.json, so frame indices mean the same instant in all views.
"""

from __future__ import annotations

import io

import numpy as np

from capture.demosaic import linear_to_srgb8
from capture.drivers import FrameReadError, frame_path, load_frame
from capture.ingest.config import IngestConfig
from capture.ingest.outputs import Encoder, Manifest, load_corrections, write
from capture.ingest.source import IngestSource
from capture.prompts import prompt_by_id
from capture.recording import read_frames_csv
from capture.sync import SyncTolerance, sync_take
from gsdata import schema
from gsdata.media.wav import read_wav, resample
from gsdata.rig import Rig
from gsdata.step import RunContext


def wav_float32(samples: np.ndarray, rate: int) -> bytes:
    from scipy.io import wavfile

    buf = io.BytesIO()
    wavfile.write(buf, rate, samples.astype(np.float32))
    return buf.getvalue()


def ingest_sequence(ctx: RunContext, source: IngestSource) -> None:
    layout, subject, sequence, p = ctx.layout, ctx.item.subject, ctx.item.sequence, ctx.params
    p: IngestConfig
    take = source.sequence_take(sequence)
    rec = source.layout
    rig = Rig.from_json(schema.read(rec.rig_file, "rig"))
    sync_channel, speech_channel = rig.channel("sync"), rig.channel("speech")
    if sync_channel is None or speech_channel is None:
        raise ValueError(f"{rec.rig_file}: audio channels must include a 'sync' and a 'speech' role")
    audio_path = rec.audio(take.take)
    audio_bytes = audio_path.read_bytes()
    audio = read_wav(audio_path)
    rows = {serial: read_frames_csv(rec.frames_csv(take.take, serial)) for serial in take.cameras}
    tolerance = SyncTolerance(max_residual_rms_s=p.max_sync_residual_ms * 1e-3, max_abs_drift_ppm=p.max_drift_ppm,
                              max_dropped_fraction=p.max_dropped_fraction,
                              max_timestamp_residual_ms=p.max_timestamp_residual_ms)
    report = sync_take(audio.channels[sync_channel.index], audio.sample_rate, rig.fps, rows, tolerance)
    corrections = load_corrections(layout.colour_calibration_file(subject))
    encoder = Encoder(p)
    manifest = Manifest(layout, source)
    warnings = list(report.problems)
    sync_json = report.to_json()
    frames_json = sync_json["frames"]
    size = None
    n = report.n_triggers
    for serial, camera_rows in rows.items():
        cam_sync = report.cameras[serial]
        valid = list(frames_json[serial]["valid"])
        issues = frames_json[serial].setdefault("issues", [])
        for row_index, row in enumerate(camera_rows):
            k = int(cam_sync.trigger_of_row[row_index])
            if k < 0 or k >= n or not valid[k]:
                continue
            try:
                path, warning = frame_path(rec.camera_dir(take.take, serial), row.file, rec.frames_csv(take.take,
                                                                                                       serial))
                warnings += [f"camera {serial} frame {k}: {warning}"] if warning else []
                frame = load_frame(path, rig.size_of(serial))
            except FrameReadError as exc:
                valid[k] = False
                issues.append({"frame": k, "kind": "corrupt", "detail": str(exc)})
                warnings.append(f"camera {serial} frame {k}: {exc}")
                continue
            linear = corrections.apply(serial, frame.linear)
            size = size or {"width": int(linear.shape[1]), "height": int(linear.shape[0])}
            for ds, data in encoder.encode(linear_to_srgb8(linear)):
                final = layout.image(subject, sequence, serial, k, downscale=ds, ext=encoder.ext)
                write(ctx, final, data)
                manifest.add(final, data, path, frame.source_sha256)
        frames_json[serial]["valid"] = valid
    for ds in p.downscales:
        ctx.out(layout.images_root(subject, sequence, ds)).mkdir(parents=True, exist_ok=True)
    write(ctx, layout.audio_original(subject, sequence), audio_bytes)
    manifest.add(layout.audio_original(subject, sequence), audio_bytes, audio_path)
    speech = resample(audio.channels[speech_channel.index], audio.sample_rate, p.speech_sample_rate)
    speech_bytes = wav_float32(speech, p.speech_sample_rate)
    write(ctx, layout.audio_speech(subject, sequence), speech_bytes)
    manifest.add(layout.audio_speech(subject, sequence), speech_bytes, audio_path)

    flags = []
    if not report.within_tolerance:
        flags.append("sync-out-of-tolerance")
    flags += [f"missing-camera:{s}" for s in source.missing_cameras]
    if any(i["kind"] == "corrupt" for f in frames_json.values() for i in f["issues"]):
        flags.append("corrupt-frames")
    text = _prompt_text(take.prompt_id)
    meta = {
        "subject": subject, "sequence": sequence, "take": take.take, "prompt_id": take.prompt_id, "text": text,
        "fps": rig.fps, "n_frames": n, "frame_range": [0, max(n - 1, 0)], "cameras": list(take.cameras),
        "audio": {"sample_rate": audio.sample_rate, "n_samples": int(audio.channels.shape[1]),
                  "speech_channel": speech_channel.index, "sync_channel": sync_channel.index},
        "sync": sync_json["sync"], "frames": frames_json, "flags": flags,
    }
    if size:
        meta["image_size"] = size
    schema.write(ctx.out(layout.sequence_meta(subject, sequence)), "sequence-meta", meta, fsync=False)
    schema.write(ctx.out(layout.sequence_manifest(subject, sequence)), "ingest-manifest",
                 manifest.doc(subject, sequence), fsync=False)
    dropped = sum(len(report.cameras[s].dropped) for s in rows)
    corrupt = sum(1 for f in frames_json.values() for i in f["issues"] if i["kind"] == "corrupt")
    ctx.report(metrics={"frames": n, "cameras": len(rows), "dropped": dropped, "corrupt": corrupt,
                        "offset_s": report.clock.offset_s, "drift_ppm": report.clock.drift_ppm,
                        "within_tolerance": report.within_tolerance}, warnings=warnings)


def _prompt_text(prompt_id: str | None) -> str | None:
    if not prompt_id:
        return None

    try:
        return prompt_by_id(prompt_id).text
    except (KeyError, ValueError):
        return None



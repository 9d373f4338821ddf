"""`gsdata synth-rig OUT`: a FLAME-format head speaking TIMIT, filmed by N cameras.

Writes OUT/recording/ exactly as rig software would, and OUT/ground_truth/ beside it. The
same config and seed give the same bytes, whatever the number of worker processes.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import shutil
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from capture.recording import RecordingLayout
from gsdata import __version__, console, schema
from gsdata.errors import GsdataError
from gsdata.media.tts import synthesize
from gsdata.media.wav import write_wav
from gsdata.rig import AudioChannel, Rig, RigCamera, write_rig
from synth.audio import trigger_pulse_train
from synth.boards import BoardSpec, background_plate, colour_response, render_board_views, render_colour_charts
from synth.cameras import rig_cameras
from synth.config import SynthRigConfig
from synth.expressions import N_SHAPE
from synth.head import build_head, write_head
from synth.motion import animate
from synth.preview import write_previews
from synth.render import CameraJob, CameraTakeResult, film
from synth.speech_rig import SOURCE, write_performance
from synth.takes import HEALTHY_OFFSET_S, SessionPlan, TakePlan, plan_session, resolve_frames
from synth.truth import TruthLayout
from tracking.flame import FlameLayer, save_flame_dir

log = logging.getLogger("gsdata.synth")

SAMPLE_RATE = 48_000
CREATED = "2026-01-01T09:00:00+00:00"
"""Fixed session start: recordings must not depend on the wall clock (same seed, same bytes)."""
SESSION_START_NS = 1_767_258_000_000_000_000
TAKE_GAP_S = 5.0
"""Free-running trigger time between takes (cameras count on, nobody saves those frames)."""


@dataclass(frozen=True)
class SynthSummary:
    out: Path
    cameras: int
    takes: int
    frames: int
    files: int
    seconds: float


def _json(path: Path, doc: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, default=_plain) + "\n")


def _plain(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def synth_rig(out: Path, config: SynthRigConfig, jobs: int = 1, force: bool = False) -> SynthSummary:
    """Generate the recording and its ground truth under `out` (`jobs` processes film cameras;
    the bytes written do not depend on it)."""

    start = time.monotonic()
    out = Path(out).absolute()
    rec, truth = RecordingLayout(out / "recording"), TruthLayout(out / "ground_truth")
    for folder in (rec.root, truth.root):
        if folder.exists() and any(folder.iterdir()):
            if not force:
                raise GsdataError(f"{folder} exists and is not empty; pass --force to replace it")
            shutil.rmtree(folder)
    _check(config)
    cameras = (rig_cameras(1, config.tracked_width, config.tracked_height, seed=config.seed) if config.tracked
               else rig_cameras(config.cameras, config.width, config.height, seed=config.seed))
    serials = [c.serial for c in cameras]
    plan = plan_session(config, serials)
    recording = [c for c in cameras if c.serial != plan.missing_camera]

    responses = {s: colour_response(s, config.seed) for s in serials}
    plates = {c.serial: background_plate(c, seed=config.seed) for c in cameras}
    shapes = {s: np.random.default_rng([config.seed, 2, i]).normal(0.0, 1.0, N_SHAPE).astype(np.float32)
              for i, s in enumerate(plan.subjects)}

    head = None
    sequence_jobs: list[CameraJob] = []
    truths: dict[str, dict] = {}
    counters = {s: int(np.random.default_rng([config.seed, 3, i]).integers(1_000, 90_000))
                for i, s in enumerate(serials)}
    clock_ns = SESSION_START_NS
    spec = BoardSpec()
    boards: list = []
    with _Filming(jobs) as filming:
        for take in plan.takes:
            if take.kind == "sequence":
                if head is None:
                    # built once the calibration takes are filming, so workers are not idle meanwhile
                    head = build_head(seed=config.seed)
                    write_head(head, truth.head_dir)
                take, n_frames, take_truth, content = _perform(take, config, head, shapes[take.subject])
                truths[take.take] = take_truth
            else:
                content = _capture_images(take, config, spec, cameras, plates, boards)
                n_frames = len(next(iter(content.values())))
            take_jobs = []
            for cam in recording:
                seed = (config.seed, 4, take.index, serials.index(cam.serial))
                common = dict(take=take.take, camera=cam, colour=responses[cam.serial],
                              background=plates[cam.serial], out_dir=str(rec.camera_dir(take.take, cam.serial)),
                              first_counter=counters[cam.serial], start_ns=clock_ns, fps=config.fps,
                              exposure_ms=config.exposure_ms, seed=seed, raw_format=config.raw_format,
                              supersample=config.supersample)
                if take.kind == "sequence":
                    take_jobs.append(CameraJob(
                        **common, head_dir=str(truth.head_dir), verts=content["verts"], expr=content["expr"],
                        landmarks=content["landmarks"], matte_dir=str(truth.matte_dir(take.take, cam.serial)),
                        dropped=frozenset([take.dropped[cam.serial]] if cam.serial in take.dropped else []),
                        truncated=frozenset([take.truncated[cam.serial]] if cam.serial in take.truncated else [])))
                else:
                    take_jobs.append(CameraJob(**common, images=tuple(content[cam.serial])))
            if take.kind == "sequence":
                sequence_jobs.extend(take_jobs)
            else:
                filming.submit(take_jobs)
            gap = int(round((n_frames / config.fps + TAKE_GAP_S) * config.fps))
            for s in counters:
                counters[s] += gap
            clock_ns += int(gap / config.fps * 1e9)
        if head is None:
            head = build_head(seed=config.seed)
            write_head(head, truth.head_dir)
        filming.submit(sequence_jobs)
        results = filming.results()
    flame_dir = write_model_folder(head, out / FLAME_FOLDER)
    _write_truth(truth, plan, cameras, responses, truths, results, shapes, config)
    _write_board_truth(truth, boards[0] if boards else None, spec)
    supplied = {name: write_performance(rec, name, shapes[t["take"].subject], t["perf"]) for name, t in truths.items()
                } if config.tracked else {}
    _write_recording(rec, plan, cameras, config, truths, supplied)
    files = sum(1 for p in rec.root.rglob("*") if p.is_file())
    frames = sum(len(r.stamps) for r in results)

    pictures = write_previews(out, rec, truth, list(truths), serials)
    summary = SynthSummary(out, len(cameras), len(plan.takes), frames, files, time.monotonic() - start)
    _json(out / "synth-rig.json", {
        "config": asdict(config), "cameras": serials, "missing_camera": plan.missing_camera,
        "takes": [t.take for t in plan.takes], "frames": frames, "files": files,
        "seconds": round(summary.seconds, 2), "pictures": [str(p.relative_to(out)) for p in pictures],
        "faults": json.loads(truth.faults.read_text())["faults"],
        "head": {"vertices": int(head.assets.n_vertices), "faces": int(head.assets.n_faces),
                 "model": "synthetic FLAME-format head (not FLAME)", "flame_dir": str(flame_dir)}})
    return summary


FLAME_FOLDER = "flame"
"""OUT/flame: the head's FLAME-format model, the folder tracking's flame_dir points at (as at a FLAME download)."""


def write_model_folder(head, folder: Path) -> Path:
    """The head's model alone (FLAME pickle, masks, landmark embedding: no texture, no motion), a folder the
    pipeline reads exactly as it reads FLAME; the pickle records its version as 'synthetic'."""

    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    return save_flame_dir(head.assets, folder)


def _check(config: SynthRigConfig) -> None:
    problems = []
    if config.cameras < 1 and not config.tracked:
        problems.append(f"--cameras must be at least 1, got {config.cameras}")
    if config.sentences < 1:
        problems.append(f"--sentences must be at least 1, got {config.sentences}")
    if config.subjects < 1:
        problems.append(f"--subjects must be at least 1, got {config.subjects}")
    size = ("--tracked-width/--tracked-height", config.tracked_width, config.tracked_height) if config.tracked else (
        "--width/--height", config.width, config.height)
    if size[1] < 64 or size[2] < 64:
        problems.append(f"{size[0]} must be at least 64, got {size[1]}x{size[2]}")
    if config.fps <= 0:
        problems.append(f"--fps must be positive, got {config.fps}")
    if problems:
        raise GsdataError("synth-rig: " + "; ".join(problems))


def _perform(take: TakePlan, config: SynthRigConfig, head, shape: np.ndarray):
    """The subject says the take's sentence: audio, motion, FLAME vertices and landmarks."""
    import torch

    utterance = synthesize(take.spoken.text, voice=config.voice, sample_rate=SAMPLE_RATE)
    perf = animate(utterance, fps=config.fps, idle_before_s=config.idle_s, idle_after_s=config.idle_s,
                   seed=config.seed * 1000 + take.index)
    n = len(perf.expr)
    take = resolve_frames(take, n)
    layer = FlameLayer(head.assets)
    with torch.no_grad():
        flame = layer(shape=torch.from_numpy(shape), expr=torch.from_numpy(perf.expr),
                      rotation=torch.from_numpy(perf.rotation), neck_pose=torch.from_numpy(perf.neck_pose),
                      jaw_pose=torch.from_numpy(perf.jaw_pose), eyes_pose=torch.from_numpy(perf.eyes_pose),
                      translation=torch.from_numpy(perf.translation))
    verts = flame.vertices.numpy().astype(np.float32)
    landmarks = flame.landmarks.numpy().astype(np.float32)
    audio = _audio(utterance.samples, take, n, config)
    speech_at = perf.speech_offset_s
    truth = {
        "take": take, "perf": perf, "verts": verts, "landmarks": landmarks, "audio": audio,
        "words": [{"word": w.word, "start_s": w.start_s + speech_at, "end_s": w.end_s + speech_at}
                  for w in utterance.words],
        "phones": [{"phone": p.phone, "start_s": p.start_s + speech_at, "end_s": p.end_s + speech_at,
                    "pause": p.is_pause} for p in utterance.phones],
    }
    return take, n, truth, {"verts": verts, "expr": perf.expr.astype(np.float32), "landmarks": landmarks}


def _audio(speech: np.ndarray, take: TakePlan, n_frames: int, config: SynthRigConfig) -> np.ndarray:
    """(2, N) float32: channel 0 the speech as the recorder's clock samples it, channel 1 the
    camera trigger pulse train."""

    sync = take.sync
    end_audio = float(sync.audio_time(n_frames / config.fps)) + 0.3
    n = int(np.ceil(end_audio * SAMPLE_RATE))
    t_video = sync.video_time(np.arange(n) / SAMPLE_RATE) - config.idle_s
    speech_channel = np.interp(t_video * SAMPLE_RATE, np.arange(len(speech)), speech, left=0.0, right=0.0)
    trigger = trigger_pulse_train(n_frames, config.fps, SAMPLE_RATE, offset_s=sync.offset_s, drift_ppm=sync.drift_ppm,
                                  exposure_ms=config.exposure_ms)
    trig = np.zeros(n, np.float32)
    trig[:min(n, len(trigger))] = trigger[:n]
    return np.stack([0.5 * speech_channel, trig]).astype(np.float32)


def _capture_images(take: TakePlan, config: SynthRigConfig, spec, cameras, plates,
                    boards: list) -> dict[str, list[np.ndarray]]:
    """Scene-linear frames per camera for a calibration take (before each camera's response)."""

    if take.kind == "background":
        return {c.serial: [plates[c.serial]] * config.background_frames for c in cameras}
    if take.kind == "colorchart":
        return {v.serial: [v.scene] for v in render_colour_charts(cameras, seed=config.seed)}
    capture = render_board_views(spec, cameras, config.board_poses, seed=config.seed)
    boards.append(capture)
    seen = {(v.pose_index, v.serial): v.image for v in capture.views}
    return {c.serial: [seen.get((i, c.serial), plates[c.serial]) for i in range(len(capture.poses))]
            for c in cameras}


class _Filming:
    """Runs camera jobs as they are submitted: on a spawn pool of `workers` processes that
    starts at once (its workers import and film calibration takes while the main process
    builds the head), or inline, in order, with one worker. Results come back in submission
    order either way, so nothing written depends on the number of workers."""

    def __init__(self, workers: int) -> None:
        self._pool = (ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
                      if workers > 1 else None)
        self._jobs: list[CameraJob] = []
        self._futures: dict[int, Future] = {}

    def __enter__(self) -> _Filming:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def submit(self, jobs: list[CameraJob]) -> None:
        """Queue a batch, longest job first, so the last jobs to finish are short ones."""
        start = len(self._jobs)
        self._jobs.extend(jobs)
        if self._pool is not None:
            for i in sorted(range(len(jobs)), key=lambda i: -jobs[i].n_frames):
                self._futures[start + i] = self._pool.submit(film, jobs[i])

    def results(self) -> list[CameraTakeResult]:
        progress = console.Progress()
        results: list[CameraTakeResult] = []
        with progress.shown():
            progress.add("synth-rig: filming", len(self._jobs))
            for i, job in enumerate(self._jobs):
                results.append(film(job) if self._pool is None else self._futures[i].result())
                progress.advance("synth-rig: filming")
        return results


def _write_truth(truth: TruthLayout, plan: SessionPlan, cameras, responses, takes: dict, results, shapes,
                 config: SynthRigConfig) -> None:
    schema.write(truth.cameras, "cameras", {
        "units": "m", "convention": "opencv", "direction": "world_2_cam",
        "cameras": {c.serial: {"width": c.width, "height": c.height, "K": c.K.tolist(),
                               "distortion": {"model": "opencv5", "coeffs": c.dist.tolist()},
                               "world_2_cam": c.world_2_cam.tolist()} for c in cameras}})
    _json(truth.colour, {s: {"matrix": r.matrix, "gains": r.gains, "combined": r.combined}
                         for s, r in responses.items()})
    faults = []
    if plan.missing_camera:
        faults.append({"fault": "missing-camera", "camera": plan.missing_camera,
                       "detail": "listed in rig.json, recorded nothing"})
    by_take = {}
    for r in results:
        by_take.setdefault(r.take, {})[r.serial] = r
    for name, t in takes.items():
        take: TakePlan = t["take"]
        perf = t["perf"]
        np.savez_compressed(truth.flame(name), shape=shapes[take.subject], expr=perf.expr, rotation=perf.rotation,
                            neck_pose=perf.neck_pose, jaw_pose=perf.jaw_pose, eyes_pose=perf.eyes_pose,
                            translation=perf.translation, frame_times_s=perf.frame_times_s)
        np.save(truth.vertices(name), t["verts"])
        serials = sorted(by_take.get(name, {}))
        np.savez_compressed(truth.landmarks(name), landmarks_3d=t["landmarks"], serials=np.array(serials),
                            landmarks_2d=np.stack([by_take[name][s].landmarks_2d for s in serials]),
                            visible=np.stack([by_take[name][s].landmarks_visible for s in serials]))
        _json(truth.timings(name), {"prompt_id": take.prompt.id, "spoken_id": take.spoken.id,
                                    "spoken_text": take.spoken.text, "fps": config.fps,
                                    "words": t["words"], "phones": t["phones"]})
        triggers = take.sync.audio_time(np.arange(len(perf.expr)) / config.fps) * SAMPLE_RATE
        _json(truth.sync(name), {"offset_s": take.sync.offset_s, "drift_ppm": take.sync.drift_ppm,
                                 "sample_rate": SAMPLE_RATE, "trigger_samples": triggers})
        for serial, frame in take.dropped.items():
            faults.append({"fault": "dropped-frame", "take": name, "camera": serial, "frame": frame})
        for serial, frame in take.truncated.items():
            faults.append({"fault": "truncated-file", "take": name, "camera": serial, "frame": frame})
        if take.spoken.id != take.prompt.id:
            faults.append({"fault": "mismatched-take", "take": name, "prompt_id": take.prompt.id,
                           "spoken_id": take.spoken.id})
        if take.sync.drift_ppm or take.sync.offset_s != HEALTHY_OFFSET_S:
            faults.append({"fault": "av-sync", "take": name, "offset_s": take.sync.offset_s,
                           "drift_ppm": take.sync.drift_ppm})
    _json(truth.faults, {"faults": faults, "requested": sorted(f.value for f in plan.faults.faults)})
    _json(truth.session, {"seed": config.seed, "config": asdict(config),
                          "subjects": {s: {"shape": shapes[s]} for s in plan.subjects},
                          "takes": [{"take": t.take, "subject": t.subject, "kind": t.kind,
                                     "prompt_id": t.prompt.id if t.prompt else None,
                                     "spoken_id": t.spoken.id if t.spoken else None} for t in plan.takes]})


def _write_board_truth(truth: TruthLayout, capture, spec) -> None:
    """Board spec, poses, and the true corners of every view (noise-free: the detector's error
    on the recorded frames is what calibration has to live with)."""
    if capture is None:
        return
    views = capture.views
    np.savez_compressed(
        truth.board,
        squares=np.array(spec.squares), square_m=spec.square_length_m, marker_m=spec.marker_length_m,
        dictionary=spec.dictionary, legacy=spec.legacy_pattern,
        world_from_board=np.stack([p.world_from_board for p in capture.poses]),
        view_pose=np.array([v.pose_index for v in views]), view_serial=np.array([v.serial for v in views]),
        view_offsets=np.cumsum([0] + [len(v.corner_ids) for v in views]),
        corner_ids=np.concatenate([v.corner_ids for v in views]) if views else np.zeros(0, np.int32),
        corners_px=np.concatenate([v.corners_px for v in views]) if views else np.zeros((0, 2)),
    )


def _write_recording(rec: RecordingLayout, plan: SessionPlan, cameras, config: SynthRigConfig, takes: dict,
                     supplied: dict[str, str]) -> None:
    """The recording's rig.json and manifest.json; `supplied`: take -> its performance file, listed as the take's
    tracking (the speech rig)."""
    for name, t in takes.items():
        write_wav(rec.audio(name), t["audio"], SAMPLE_RATE)
    rig = Rig(name=f"gsdata synthetic rig ({len(cameras)} cameras)", fps=config.fps, exposure_ms=config.exposure_ms,
              cameras=tuple(RigCamera(serial=c.serial, width=c.width, height=c.height, bayer_pattern="RGGB",
                                      bit_depth=12, model="gsdata-sim") for c in cameras),
              sample_rate=SAMPLE_RATE, channels=(AudioChannel(0, "speech", "lavalier"), AudioChannel(1, "sync",
                                                                                                     "trigger")))
    write_rig(rec.rig_file, rig)
    entries = []
    for take in plan.takes:
        cams = {}
        for c in cameras:
            folder = rec.camera_dir(take.take, c.serial)
            if folder.is_dir():
                n = sum(1 for p in folder.iterdir() if p.suffix in (".dng", ".raw"))
                cams[c.serial] = {"format": config.raw_format, "frames": n,
                                  "path": str(folder.relative_to(rec.root))}
        entry = {"take": take.take, "kind": take.kind, "subject": take.subject, "started": CREATED, "cameras": cams,
                 "prompt_id": take.prompt.id if take.prompt else None,
                 "audio": str(rec.audio(take.take).relative_to(rec.root)) if take.kind == "sequence" else None}
        if take.take in supplied:
            entry["tracking"] = {"path": supplied[take.take], "source": SOURCE}
        entries.append(entry)
    files = sorted(p for p in rec.root.rglob("*") if p.is_file())
    schema.write(rec.manifest, "recording-manifest", {
        "recording": f"synthetic-seed{config.seed}", "created": CREATED, "rig": "rig.json",
        "software": f"gsdata synth-rig {__version__}", "takes": entries,
        "files": [{"path": str(p.relative_to(rec.root)), "size": p.stat().st_size} for p in files]})

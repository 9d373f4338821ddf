"""The speech rig's supplied tracking: each take's performance, written into the recording as its tracking.

A speech model needs more sentences than tracking can afford here (seconds of CPU per frame), so `gsdata
synth-rig --tracked` films one frontal camera and writes, beside each sequence take's frames, the FLAME
parameters the head performed (NeRSemble tracking.npz in the recording, listed in manifest.json as the take's
``tracking`` with ``source: synthetic-ground-truth``). Ingest carries the mark into source.json; the tracking
stage's `track-supplied` step turns the file into the sequence's tracking outputs, and the steps that only
serve fitting are not planned for such a subject.
"""

from __future__ import annotations

import numpy as np

from capture.recording import RecordingLayout
from synth.motion import Performance
from tracking.fitting.formats import write_tracking_npz
from tracking.fitting.params import FlameSequence

SOURCE = "synthetic-ground-truth"
"""The tracking manifest's mark of a performance that was never tracked (gsdata release refuses it)."""


def performance_sequence(shape: np.ndarray, perf: Performance) -> FlameSequence:
    """A take's performance (every frame) as tracking's FlameSequence of the synthetic head."""
    return FlameSequence(shape=shape, expr=perf.expr, rotation=perf.rotation, neck_pose=perf.neck_pose,
                         jaw_pose=perf.jaw_pose, eyes_pose=perf.eyes_pose, translation=perf.translation,
                         frames=np.arange(len(perf.expr)), flame_version="synthetic")


def write_performance(rec: RecordingLayout, take: str, shape: np.ndarray, perf: Performance) -> str:
    """Write the take's performance as its supplied tracking; returns its path relative to the recording."""
    path = rec.tracking(take)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_tracking_npz(path, performance_sequence(shape, perf), fsync=False)
    return str(path.relative_to(rec.root))

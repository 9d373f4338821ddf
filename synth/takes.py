"""What the synthetic session consists of: takes, their prompts, clocks and injected faults.

Everything here is decided up front from the seed, so that rendering can run in any order
and in parallel and still give the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from capture.prompts import Prompt, load_prompts
from synth.config import SynthRigConfig
from synth.faults import Fault, FaultSet

TakeKind = Literal["sequence", "charuco", "background", "colorchart"]

HEALTHY_OFFSET_S = 0.2
"""The audio recorder is armed this long before the first camera trigger of a take."""


@dataclass(frozen=True)
class SyncModel:
    """Audio clock against the camera trigger clock: t_audio = offset + t_video * (1 + drift)."""

    offset_s: float
    drift_ppm: float

    def audio_time(self, t_video: np.ndarray | float) -> np.ndarray | float:
        return self.offset_s + np.asarray(t_video) * (1.0 + self.drift_ppm * 1e-6)

    def video_time(self, t_audio: np.ndarray | float) -> np.ndarray | float:
        return (np.asarray(t_audio) - self.offset_s) / (1.0 + self.drift_ppm * 1e-6)


@dataclass(frozen=True)
class TakePlan:
    """One take: a prompt read aloud, or a calibration capture."""

    take: str
    subject: str
    kind: TakeKind
    index: int
    """Position of the take in the session (seeds derive from it)."""
    prompt: Prompt | None = None
    """What the take is filed under."""
    spoken: Prompt | None = None
    """What the subject actually said (differs from `prompt` in a mismatched take)."""
    sync: SyncModel = SyncModel(HEALTHY_OFFSET_S, 0.0)
    dropped: dict[str, int] = field(default_factory=dict)
    """camera serial -> frame index lost in transfer."""
    truncated: dict[str, int] = field(default_factory=dict)
    """camera serial -> frame index whose file is cut short."""


@dataclass(frozen=True)
class SessionPlan:
    subjects: tuple[str, ...]
    takes: tuple[TakePlan, ...]
    missing_camera: str | None
    faults: FaultSet


def choose_prompts(n: int, rng: np.random.Generator) -> list[Prompt]:
    """SA1 and SA2 first (every subject reads them), then seeded SX / SI sentences."""
    prompts = [p for p in load_prompts() if p.category != "free-form"]
    sa = [p for p in prompts if p.category == "SA"]
    rest = [p for p in prompts if p.category != "SA"]
    picks = [rest[i] for i in rng.choice(len(rest), size=max(0, n - len(sa)), replace=False)]
    return (sa + picks)[:n]


def plan_session(config: SynthRigConfig, serials: list[str]) -> SessionPlan:
    """Takes of every subject, with the faults placed on concrete takes, cameras and frames."""
    faults = FaultSet.parse(config.faults)
    rng = np.random.default_rng([config.seed, 1])
    subjects = tuple(f"S{config.first_subject + i}" for i in range(config.subjects))
    missing = serials[-1] if Fault.MISSING_CAMERA in faults and len(serials) >= 3 else None
    recording = [s for s in serials if s != missing]
    takes: list[TakePlan] = []
    for subject in subjects:
        for kind in () if config.tracked else ("charuco", "background", "colorchart"):
            takes.append(TakePlan(f"{subject}_{kind}", subject, kind, len(takes)))  # type: ignore[arg-type]
        prompts = choose_prompts(config.sentences, rng)
        others = [p for p in load_prompts() if p.category in ("SX", "SI") and p not in prompts]
        first_sequence = True
        for i, prompt in enumerate(prompts):
            spoken = prompt
            if Fault.MISMATCHED_TAKE in faults and subject == subjects[0] and i == len(prompts) - 1:
                spoken = others[int(rng.integers(len(others)))]
            sync = SyncModel(HEALTHY_OFFSET_S, 0.0)
            if Fault.AV_SYNC in faults:
                sync = SyncModel(HEALTHY_OFFSET_S + float(rng.uniform(0.01, 0.08)), float(rng.uniform(15.0, 60.0)))
            dropped: dict[str, int] = {}
            truncated: dict[str, int] = {}
            if first_sequence and subject == subjects[0]:
                if Fault.DROPPED_FRAME in faults and len(recording) >= 2:
                    dropped[recording[1]] = -1  # resolved to a frame once the take's length is known
                if Fault.TRUNCATED_FILE in faults:
                    truncated[recording[0]] = -1
            takes.append(TakePlan(f"{subject}_{prompt.id}", subject, "sequence", len(takes), prompt, spoken,
                                  sync, dropped, truncated))
            first_sequence = False
    return SessionPlan(subjects, tuple(takes), missing, faults)


def resolve_frames(plan: TakePlan, n_frames: int) -> TakePlan:
    """Place a take's frame faults once its length is known (a third and a half into it)."""
    from dataclasses import replace

    return replace(plan, dropped={c: n_frames // 2 for c in plan.dropped},
                   truncated={c: n_frames // 3 for c in plan.truncated})

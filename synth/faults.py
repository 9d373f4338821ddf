"""Faults the synthetic rig can inject, each listed in ground_truth/faults.json when it is."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from gsdata.errors import ConfigError


class Fault(str, Enum):
    """The faults every real session eventually shows."""

    DROPPED_FRAME = "dropped-frame"
    """One camera loses one frame in transfer: no file, a gap in its counters and timestamps."""
    AV_SYNC = "av-sync"
    """The audio recorder starts at an offset from the first trigger and its clock drifts."""
    TRUNCATED_FILE = "truncated-file"
    """One raw frame file is cut short, as by a full disk or a killed writer."""
    MISMATCHED_TAKE = "mismatched-take"
    """A take whose speech is another sentence than the prompt it is filed under."""
    MISSING_CAMERA = "missing-camera"
    """A camera listed in rig.json recorded nothing (unplugged, or its writer crashed)."""


ALL = tuple(Fault)


@dataclass(frozen=True)
class FaultSet:
    """Which faults to inject."""

    faults: frozenset[Fault] = frozenset()

    def __contains__(self, fault: Fault) -> bool:
        return fault in self.faults

    @classmethod
    def parse(cls, text: str) -> FaultSet:
        """'all', 'none' / '' or a comma-separated list of fault names."""
        text = text.strip().lower()
        if text == "all":
            return cls(frozenset(ALL))
        if text in ("", "none"):
            return cls()
        chosen = set()
        for name in (t.strip() for t in text.split(",") if t.strip()):
            try:
                chosen.add(Fault(name))
            except ValueError:
                known = ", ".join(f.value for f in ALL)
                raise ConfigError(f"--faults: unknown fault {name!r}; known: all, none, {known}") from None
        return cls(frozenset(chosen))

"""The rig a subject was captured with: cameras by serial and audio channels (rig.json)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from gsdata import schema


@dataclass(frozen=True)
class RigCamera:
    """One camera of the rig, named by its serial."""

    serial: str
    width: int
    height: int
    bayer_pattern: str = "RGGB"
    bit_depth: int = 12
    label: str = ""
    model: str = ""


@dataclass(frozen=True)
class AudioChannel:
    """One channel of the rig's audio recorder and what it carries."""

    index: int
    role: str
    name: str = ""


@dataclass(frozen=True)
class Rig:
    """Cameras, frame rate, exposure and audio channels of a capture rig."""

    name: str
    fps: float
    exposure_ms: float
    cameras: tuple[RigCamera, ...]
    sample_rate: int
    channels: tuple[AudioChannel, ...]

    @property
    def serials(self) -> list[str]:
        return [c.serial for c in self.cameras]

    def size_of(self, serial: str) -> tuple[int, int] | None:
        """(width, height) rig.json gives camera ``serial``, None for a serial it does not list."""
        return next(((c.width, c.height) for c in self.cameras if c.serial == serial), None)

    def channel(self, role: str) -> AudioChannel | None:
        return next((c for c in self.channels if c.role == role), None)

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "fps": self.fps,
            "exposure_ms": self.exposure_ms,
            "cameras": [{k: v for k, v in asdict(c).items() if v != ""} for c in self.cameras],
            "audio": {"sample_rate": self.sample_rate,
                      "channels": [{k: v for k, v in asdict(c).items() if v != ""} for c in self.channels]},
        }

    @classmethod
    def from_json(cls, doc: dict) -> Rig:
        return cls(
            name=doc["name"],
            fps=float(doc["fps"]),
            exposure_ms=float(doc["exposure_ms"]),
            cameras=tuple(RigCamera(**c) for c in doc["cameras"]),
            sample_rate=int(doc["audio"]["sample_rate"]),
            channels=tuple(AudioChannel(**c) for c in doc["audio"]["channels"]),
        )


def read_rig(path: Path) -> Rig:
    """Load and validate a rig.json."""
    return Rig.from_json(schema.read(path, "rig"))


def write_rig(path: Path, rig: Rig) -> None:
    schema.write(path, "rig", rig.to_json())

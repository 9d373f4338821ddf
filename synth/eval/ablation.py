"""`gsdata eval --ablate`: ablations as named changes of a trained model's own config.

Each evaluator with ablations (avatar: Table 2, speech: Table 4) lists them as `Ablation`s and retrains its
model once per row with `Ablation.apply(config)`; `gsdata eval` passes the `AblateOptions` of the command
line to every evaluator whose ``evaluate`` takes ``ablate``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from gsdata.config import override


@dataclass(frozen=True)
class AblateOptions:
    """What `gsdata eval --ablate` asks of the evaluators."""

    iterations: int | None = None
    """Training iterations of each avatar ablation row (--ablate-iterations); None: the trained config's."""


@dataclass(frozen=True)
class Ablation:
    """One ablation row: a name (metric suffix, scratch folder), a label (table row) and config changes."""

    name: str
    label: str
    changes: dict[str, Any] = field(default_factory=dict)
    """Dotted config keys -> values (``{"colour.mode": "sh"}``), applied with gsdata.config.override."""

    def apply(self, config: Any) -> Any:
        """``config`` with this row's changes."""
        return override(config, self.changes, f"ablation {self.name}")

"""The two attention masks of the motion decoder, as PyTorch boolean masks (True = may NOT attend)."""

from __future__ import annotations

import torch


def causal_mask(n: int, device: torch.device | None = None) -> torch.Tensor:
    """Eq. 12's look-ahead mask: frame i attends to frames j <= i only. (n, n), True above the diagonal."""
    return torch.triu(torch.ones(n, n, dtype=torch.bool, device=device), diagonal=1)


def alignment_mask(n_target: int, n_memory: int, device: torch.device | None = None) -> torch.Tensor:
    """Eq. 13's diagonal mask M = delta_ij: target frame i attends to memory frame i alone.
    (n_target, n_memory), False on the diagonal only."""
    if n_target != n_memory:
        raise ValueError(f"alignment mask: {n_target} target frames but {n_memory} memory frames; "
                         f"the motion features must be at the sequence's frame rate")
    return ~torch.eye(n_target, dtype=torch.bool, device=device)

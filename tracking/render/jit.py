"""numba for the renderer's compiled searches, or None where it is not installed (the tensor code runs)."""

from __future__ import annotations

try:
    import numba
except ImportError:  # pragma: no cover - a declared dependency; without it the tensor reference runs
    numba = None


def available() -> bool:
    """Whether the compiled searches can run here (numba importable)."""
    return numba is not None

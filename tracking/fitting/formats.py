"""The files FLAME tracking writes, in the layouts GaussianAvatars / VHAP and NeRSemble read, with readers.

- ``flame_param/{t:05d}.npz`` (GaussianAvatars, one per timestep): translation (1,3), rotation (1,3),
  neck_pose (1,3), jaw_pose (1,3), eyes_pose (1,6), expr (1,E), shape (S,), static_offset (1,V,3),
  all float32, poses axis-angle. GaussianAvatars builds ``FlameHead(300, 100)`` and takes shape and
  static_offset from timestep 0 only, so exports for it pad to S = 300, E = 100. V is FLAME's vertex
  count (5023): GaussianAvatars pads the 120 teeth vertices onto static_offset itself.
- ``canonical_flame_param.npz`` (GaussianAvatars): the same keys with every pose and expression zero;
  its presence is what makes GaussianAvatars read a folder as a FLAME dataset.
- ``tracking.npz`` (the NeRSemble benchmark's tracked FLAME parameters): shape (1,S), expression (T,E),
  rotation (T,3), translation (T,3), jaw (T,3), neck (T,3), eyes (T,6), frames (T,), scale (1,1).
  Two extra keys make a round trip lossless: ``flame_version`` (a 0-d unicode array) and, when the
  sequence has one, ``static_offset`` (1,V,3). NeRSemble's readers index the file by key, so they
  ignore both.

Zero padding of shape / expression is exact: FLAME's blendshapes are linear and a zero coefficient adds
nothing. Truncation is not, so asking for fewer coefficients than the parameters hold is an error.
Every file is written to a temporary name and renamed into place (:mod:`gsdata.atomic`); readers open
npz files with ``allow_pickle=False`` so a file cannot run code.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from gsdata import atomic
from tracking.fitting.params import FlameSequence

FLAME_PARAM_WIDTHS = {"translation": 3, "rotation": 3, "neck_pose": 3, "jaw_pose": 3, "eyes_pose": 6}
"""Per-frame pose keys of a GaussianAvatars flame_param file and their widths (each stored as (1, width))."""

NERSEMBLE_POSES = {"rotation": ("rotation", 3), "translation": ("translation", 3), "jaw": ("jaw_pose", 3),
                   "neck": ("neck_pose", 3), "eyes": ("eyes_pose", 6)}
"""NeRSemble tracking key -> (FlameSequence field, width) of the (T, width) pose arrays."""


class FlameFileError(ValueError):
    """A FLAME parameter file cannot be written as asked, or a file read is not in the documented layout."""


def _padded(values: np.ndarray, width: int | None, what: str) -> np.ndarray:
    """Zero-pad the last axis of ``values`` (..., N) to ``width`` (None keeps N); never truncates."""
    n = values.shape[-1]
    if width is None or width == n:
        return values
    if width < n:
        raise FlameFileError(f"{what}: the parameters hold {n} coefficients, {width} asked for; "
                             f"dropping coefficients would change the mesh, so it is refused")
    pad = [(0, 0)] * (values.ndim - 1) + [(0, width - n)]
    return np.pad(values, pad)


def _static_offset(seq: FlameSequence, n_vertices: int | None, what: str) -> np.ndarray:
    """(1, V, 3) float32: the sequence's static offset, or zeros for ``n_vertices`` vertices."""
    if seq.static_offset is None:
        if n_vertices is None:
            raise FlameFileError(f"{what}: the sequence has no static_offset; pass n_vertices (5023 for FLAME) "
                                 f"so zeros of the right size can be written")
        return np.zeros((1, n_vertices, 3), dtype=np.float32)
    if n_vertices is not None and n_vertices != len(seq.static_offset):
        raise FlameFileError(f"{what}: static_offset has {len(seq.static_offset)} vertices, n_vertices={n_vertices}")
    return seq.static_offset[None].astype(np.float32)


def flame_param_arrays(seq: FlameSequence, i: int | None, n_shape: int | None = None, n_expr: int | None = None,
                       n_vertices: int | None = None, what: str = "flame_param") -> dict[str, np.ndarray]:
    """The arrays of one GaussianAvatars flame_param file: frame ``i`` of ``seq``, or (``i`` None) the canonical
    pose (every pose and expression zero). float32; shapes as in the module docstring."""
    if i is not None and not 0 <= i < seq.n_frames:
        raise FlameFileError(f"{what}: frame row {i} is outside the sequence's {seq.n_frames} frames")
    arrays = {key: (getattr(seq, key)[i:i + 1] if i is not None else np.zeros((1, width), np.float32))
              for key, width in FLAME_PARAM_WIDTHS.items()}
    expr = seq.expr[i:i + 1] if i is not None else np.zeros((1, seq.n_expr), np.float32)
    arrays["expr"] = _padded(expr, n_expr, f"{what}: expr")
    arrays["shape"] = _padded(seq.shape, n_shape, f"{what}: shape")
    arrays["static_offset"] = _static_offset(seq, n_vertices, what)
    return {key: np.ascontiguousarray(value, dtype=np.float32) for key, value in arrays.items()}


def _write_npz(path: Path, arrays: dict[str, np.ndarray], fsync: bool) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic.write_bytes(Path(path), buffer.getvalue(), fsync=fsync)


def write_flame_param(path: Path, seq: FlameSequence, i: int, n_shape: int | None = None, n_expr: int | None = None,
                      *, n_vertices: int | None = None, fsync: bool = True) -> None:
    """One GaussianAvatars flame_param npz for row ``i`` of ``seq``.

    ``n_shape`` / ``n_expr`` zero-pad shape / expr (300 / 100 for GaussianAvatars); fewer than held is an
    error. ``n_vertices`` sizes the zero static_offset of a sequence without one (required then), and when
    given for a sequence with one it must match. ``fsync`` False skips the flush to disk (the rename stays
    atomic), for files inside a folder that is itself published by a rename.
    """
    _write_npz(path, flame_param_arrays(seq, i, n_shape, n_expr, n_vertices, what=str(path)), fsync)


def write_canonical_flame_param(path: Path, seq: FlameSequence, n_shape: int | None = None,
                                n_expr: int | None = None, *, n_vertices: int | None = None,
                                fsync: bool = True) -> None:
    """GaussianAvatars' canonical_flame_param.npz: the subject's shape and static offset, every pose and
    expression zero. Arguments as in :func:`write_flame_param`."""
    _write_npz(path, flame_param_arrays(seq, None, n_shape, n_expr, n_vertices, what=str(path)), fsync)


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an npz file, loaded without pickle; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FlameFileError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FlameFileError(f"{path}: not a readable npz file (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (zipfile.BadZipFile, OSError, EOFError) as error:
        raise FlameFileError(f"{path}: not a readable npz file ({error})") from error
    except ValueError as error:
        raise FlameFileError(f"{path}: holds an object (pickled) array, which is not read ({error})") from error


def _require(data: dict[str, np.ndarray], path: Path, key: str, shape: tuple[int | None, ...],
             kind: str = "f") -> np.ndarray:
    """data[key] with the given shape (None = any size) and dtype kind ('f' float, 'i' integer)."""
    if key not in data:
        raise FlameFileError(f"{path}: missing key {key!r} (has {', '.join(sorted(data)) or 'no keys'})")
    value = data[key]
    wanted = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ("," if len(shape) == 1 else "") + ")"
    if value.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, value.shape)):
        raise FlameFileError(f"{path}: key {key!r} has shape {value.shape}, expected {wanted}")
    kinds = {"f": "fiu", "i": "iu"}[kind]
    if value.dtype.kind not in kinds:
        raise FlameFileError(f"{path}: key {key!r} has dtype {value.dtype}, expected "
                             f"{'a number' if kind == 'f' else 'an integer'} array")
    if kind == "f" and not np.all(np.isfinite(value)):
        raise FlameFileError(f"{path}: key {key!r} holds non-finite values")
    return value.astype(np.float32) if kind == "f" else value.astype(np.int64)


def read_flame_param(path: Path) -> dict[str, np.ndarray]:
    """A GaussianAvatars flame_param (or canonical_flame_param) npz -> its arrays, float32, checked.

    Required: the five poses (1, width), expr (1, E), shape (S,). Optional and returned when present:
    static_offset and dynamic_offset (1, V, 3). Other keys are not returned.
    """
    path = Path(path)
    data = _load_npz(path)
    out = {key: _require(data, path, key, (1, width)) for key, width in FLAME_PARAM_WIDTHS.items()}
    out["expr"] = _require(data, path, "expr", (1, None))
    out["shape"] = _require(data, path, "shape", (None,))
    for key in ("static_offset", "dynamic_offset"):
        if key in data:
            out[key] = _require(data, path, key, (1, None, 3))
    return out


def write_tracking_npz(path: Path, seq: FlameSequence, n_shape: int | None = None, n_expr: int | None = None,
                       *, fsync: bool = True) -> None:
    """The NeRSemble benchmark's tracking npz of a whole sequence (keys in the module docstring).

    ``n_shape`` / ``n_expr`` zero-pad as in :func:`write_flame_param` (NeRSemble's own files hold 300 / 100).
    scale is 1.0: FlameSequence's vertices are already in metres.
    """
    what = str(path)
    arrays = {"shape": _padded(seq.shape, n_shape, f"{what}: shape")[None],
              "expression": _padded(seq.expr, n_expr, f"{what}: expression"),
              **{key: getattr(seq, field) for key, (field, _) in NERSEMBLE_POSES.items()}}
    arrays = {key: np.ascontiguousarray(value, dtype=np.float32) for key, value in arrays.items()}
    arrays["frames"] = seq.frames.astype(np.int64)
    arrays["scale"] = np.ones((1, 1), np.float32)
    arrays["flame_version"] = np.array(seq.flame_version)
    if seq.static_offset is not None:
        arrays["static_offset"] = seq.static_offset[None].astype(np.float32)
    _write_npz(path, arrays, fsync)


def read_tracking_npz(path: Path, flame_version: str | None = None) -> FlameSequence:
    """A NeRSemble benchmark tracking npz -> FlameSequence.

    ``flame_version`` is used when the file has no ``flame_version`` key (a file NeRSemble wrote) and must
    agree with it otherwise. scale must be 1: FlameSequence has no global scale, and dropping one would
    change every vertex.
    """
    path = Path(path)
    data = _load_npz(path)
    frames = _require(data, path, "frames", (None,), kind="i")
    n = len(frames)
    shape = _require(data, path, "shape", (1, None))[0]
    expression = _require(data, path, "expression", (n, None))
    poses = {field: _require(data, path, key, (n, width)) for key, (field, width) in NERSEMBLE_POSES.items()}
    scale = _require(data, path, "scale", (1, 1))
    if not np.isclose(scale[0, 0], 1.0, rtol=0.0, atol=1e-7):
        raise FlameFileError(f"{path}: key 'scale' is {float(scale[0, 0])}; only scale 1 is read "
                             f"(FlameSequence has no global scale)")
    stored = data.get("flame_version")
    if stored is not None:
        if stored.dtype.kind != "U" or stored.ndim != 0:
            raise FlameFileError(f"{path}: key 'flame_version' has dtype {stored.dtype} and shape {stored.shape}, "
                                 f"expected a 0-d string array")
        stored = str(stored)
        if flame_version is not None and flame_version != stored:
            raise FlameFileError(f"{path}: key 'flame_version' is {stored!r}, the caller expected {flame_version!r}")
    version = stored if stored is not None else flame_version
    if version is None:
        raise FlameFileError(f"{path}: missing key 'flame_version' (a file NeRSemble wrote): pass flame_version")
    static_offset = _require(data, path, "static_offset", (1, None, 3))[0] if "static_offset" in data else None
    return FlameSequence(shape=shape, expr=expression, frames=frames, flame_version=version,
                         static_offset=static_offset, **poses)

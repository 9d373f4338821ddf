"""Restricted unpickling of FLAME-format files (model pickles, region masks, landmark .npy).

A pickle runs code while it loads, and FLAME files are downloaded by hand from a web page, so
nothing here uses ``pickle.load`` directly. The unpickler admits only the globals that numpy
arrays, scipy.sparse matrices, chumpy arrays (evaluated to numpy without chumpy) and, for the
DECA-style landmark embedding, torch tensors need; every other global is refused with an error
that names the file and the global.
"""

from __future__ import annotations

import ast
import io
import logging
import pickle
import struct
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

log = logging.getLogger(__name__)

NPY_MAGIC = b"\x93NUMPY"


class UnsafePickleError(ValueError):
    """The pickle references a global outside the allow-list (it could run code)."""


class PickleFormatError(ValueError):
    """The file is not the pickle / .npy layout that was expected."""


class ChumpyNode:
    """A chumpy object seen in a pickle, kept as its pickled state (chumpy is never imported).

    ``kind`` is the dotted class name (``chumpy.ch.Ch``, ``chumpy.reordering.Select``, ...);
    ``state`` is the instance ``__dict__`` that chumpy's ``__getstate__`` wrote, where a plain
    ``Ch`` holds its value under ``x``.
    """

    kind: ClassVar[str] = "chumpy"

    def __new__(cls, *args: Any) -> ChumpyNode:
        node = object.__new__(cls)
        node.args = args
        node.state = {}
        return node

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2 and isinstance(state[0], dict):
            state = state[0]
        if not isinstance(state, dict):
            raise PickleFormatError(f"{self.kind}: pickled state is {type(state).__name__}, expected a dict")
        self.state = dict(state)

    def __repr__(self) -> str:
        return f"ChumpyNode({self.kind}, keys={sorted(self.state)})"


_CHUMPY_CLASSES: dict[str, type[ChumpyNode]] = {}


def _chumpy_class(module: str, name: str) -> type[ChumpyNode]:
    """One stub class per chumpy class name, so memoised references keep their identity."""
    kind = f"{module}.{name}"
    if kind not in _CHUMPY_CLASSES:
        _CHUMPY_CLASSES[kind] = type(name, (ChumpyNode,), {"kind": kind, "__module__": __name__})
    return _CHUMPY_CLASSES[kind]


def _encode_latin1(text: str, encoding: str = "latin1") -> bytes:
    # Python 3 writes bytes as _codecs.encode(str, 'latin1') in protocols < 3; any other codec
    # would be an arbitrary transformation, so only that one is honoured.
    if encoding.lower().replace("-", "") != "latin1" or not isinstance(text, str):
        raise UnsafePickleError(f"_codecs.encode with codec {encoding!r} is not allowed")
    return text.encode("latin1")


def _rebuild_tensor(storage: Any, *args: Any) -> Any:
    import torch

    if not isinstance(storage, (torch.TypedStorage, torch.UntypedStorage)):
        raise UnsafePickleError(f"torch tensor rebuilt from a {type(storage).__name__}, expected a storage")
    return torch._utils._rebuild_tensor_v2(storage, *args)


def _storage_from_bytes(payload: bytes | str) -> Any:
    import torch

    if isinstance(payload, str):
        payload = payload.encode("latin1")
    # torch's own restricted unpickler reads the nested torch.save stream.
    return torch.load(io.BytesIO(payload), weights_only=True)


PLAIN_KINDS = "biufc"
"""numpy dtype kinds an array from a FLAME file may have: bool, integers, floats, complex."""

MAX_ELEMENTS = 1 << 28
"""Most elements one array may hold (FLAME 2023's posedirs have about 7e6)."""

MAX_DEPTH = 100
"""Deepest container nesting :func:`to_plain` follows (FLAME files nest fewer than ten levels)."""

MAX_ITEMS = 10_000_000
"""Most objects the loaded structure may expand to, a shared reference counted each time it is
reached (bounds "billion laughs" pickles, whose memo references nest exponentially)."""

MAX_FILE_BYTES = 4 << 30
"""Largest FLAME file read (FLAME 2023 with its masks is about 100 MB)."""


class PickledDtype:
    """``numpy.dtype(code)`` as a pickle asks for it: only a plain numeric, bool or object code,
    and a BUILD state only if it is exactly the state numpy writes for that code (numpy's own
    ``dtype.__setstate__`` would accept fields, subarrays and cleared flags, i.e. forged
    object pointers)."""

    def __init__(self, code: Any, align: Any = False, copy: Any = True) -> None:
        if not isinstance(code, str) or align:
            raise UnsafePickleError(f"numpy.dtype({code!r}, align={align!r}) is not a plain dtype")
        try:
            dtype = np.dtype(code)
        except TypeError as exc:
            raise UnsafePickleError(f"numpy.dtype({code!r}) is not a dtype ({exc})") from exc
        if dtype.kind not in PLAIN_KINDS + "O" or dtype.fields is not None or dtype.subdtype is not None:
            raise UnsafePickleError(f"numpy.dtype({code!r}) is not a plain numeric / bool dtype")
        self.dtype = dtype

    def __setstate__(self, state: Any) -> None:
        order = state[1] if isinstance(state, tuple) and len(state) > 1 else None
        dtype = self.dtype.newbyteorder(order) if order in ("<", ">") else self.dtype
        expected = dtype.__reduce__()[2]
        same = isinstance(state, tuple) and state[0] in (3, 4) and state[1:8] == expected[1:8]
        if not same or state[8:] not in ((), (None,)):
            raise UnsafePickleError(
                f"numpy.dtype({self.dtype.str!r}) with state {state!r}: only the state numpy writes "
                f"for that dtype ({expected!r}) is allowed")
        self.dtype = dtype


def _plain_dtype(spec: Any, what: str, *, objects: bool = False) -> np.dtype:
    if not isinstance(spec, PickledDtype):
        raise UnsafePickleError(f"{what}: dtype given as {type(spec).__name__}, expected numpy.dtype")
    if spec.dtype.kind == "O" and not objects:
        raise UnsafePickleError(f"{what}: object dtype is not allowed here")
    return spec.dtype


def _element_count(shape: Any, what: str) -> int:
    if not isinstance(shape, tuple) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise PickleFormatError(f"{what}: shape {shape!r} is not a tuple of non-negative ints")
    count = 1
    for n in shape:
        count *= n
    if count > MAX_ELEMENTS:
        raise PickleFormatError(f"{what}: shape {shape} holds {count} elements, more than {MAX_ELEMENTS}")
    return count


def _as_bytes(raw: Any, what: str) -> bytes:
    if isinstance(raw, str):  # Python 2 pickles read with encoding='latin1'
        return raw.encode("latin1")
    if isinstance(raw, (bytes, bytearray)):
        return bytes(raw)
    if isinstance(raw, pickle.PickleBuffer):
        return bytes(raw.raw())
    raise PickleFormatError(f"{what}: raw data is {type(raw).__name__}, expected bytes")


def _array_from_bytes(raw: Any, dtype: np.dtype, shape: tuple, fortran: bool, what: str) -> np.ndarray:
    count = _element_count(shape, what)
    data = _as_bytes(raw, what)
    if len(data) != count * dtype.itemsize:
        raise PickleFormatError(f"{what}: {len(data)} bytes of data for shape {shape} of {dtype} "
                                f"({count * dtype.itemsize} expected)")
    flat = np.frombuffer(data, dtype=dtype, count=count)
    return flat.reshape(shape, order="F" if fortran else "C").copy()


def _array_from_objects(raw: Any, shape: tuple, fortran: bool, what: str) -> np.ndarray:
    count = _element_count(shape, what)
    if not isinstance(raw, list) or len(raw) != count:
        raise UnsafePickleError(f"{what}: an object array's data must be a list of {count} items")
    flat = np.empty(count, dtype=object)
    for i, item in enumerate(raw):
        flat[i] = item
    return flat.reshape(shape, order="F" if fortran else "C")


class PickledArray:
    """What ``numpy._core.multiarray._reconstruct`` returns here: an empty holder whose BUILD
    state (shape, dtype, order, data) is validated and turned into a new ndarray by this module,
    never by ``ndarray.__setstate__``. :func:`to_plain` replaces the holder by ``array``."""

    array: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise PickleFormatError(f"ndarray state {type(state).__name__} is not numpy's layout")
        shape, spec, fortran, raw = state[-4:]
        dtype = _plain_dtype(spec, "ndarray", objects=True)
        if dtype.kind == "O":
            self.array = _array_from_objects(raw, shape, bool(fortran), "ndarray")
        else:
            self.array = _array_from_bytes(raw, dtype, shape, bool(fortran), "ndarray")


def _reconstruct(cls: Any, shape: Any, typecode: Any) -> PickledArray:
    if cls is not np.ndarray:
        raise UnsafePickleError(f"numpy _reconstruct of {cls!r} is not allowed (only numpy.ndarray)")
    return PickledArray()


def _scalar(spec: Any, raw: Any = None) -> np.generic:
    dtype = _plain_dtype(spec, "numpy scalar")
    return _array_from_bytes(raw, dtype, (), False, "numpy scalar")[()]


def _frombuffer(buffer: Any, spec: Any, shape: Any, order: Any) -> np.ndarray:
    return _array_from_bytes(buffer, _plain_dtype(spec, "numpy array"), shape, order == "F", "numpy array")


def _empty_bytes(*args: Any) -> bytes:
    # Protocol 0/1 pickles write an empty bytes object as __builtin__.bytes().
    if args:
        raise UnsafePickleError(f"bytes{args!r} is not allowed (only bytes())")
    return b""


def _numpy_globals() -> dict[tuple[str, str], Any]:
    # numpy 1.x names (numpy.core.*) and 2.x names (numpy._core.*) both map to the validating
    # builders above; numpy's own _reconstruct and dtype are never handed to the pickle.
    table: dict[tuple[str, str], Any] = {
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): PickledDtype,
    }
    for core in ("numpy.core", "numpy._core"):
        table[(f"{core}.multiarray", "_reconstruct")] = _reconstruct
        table[(f"{core}.multiarray", "scalar")] = _scalar
        table[(f"{core}.numeric", "_frombuffer")] = _frombuffer
    return table


def _scipy_globals() -> dict[tuple[str, str], Any]:
    table: dict[tuple[str, str], Any] = {}
    for fmt, cls in (("csc", sp.csc_matrix), ("csr", sp.csr_matrix), ("coo", sp.coo_matrix)):
        for module in ("scipy.sparse", f"scipy.sparse.{fmt}", f"scipy.sparse._{fmt}"):
            table[(module, f"{fmt}_matrix")] = cls
    return table


_SAFE_CLASSES: tuple[type, ...] = (sp.csc_matrix, sp.csr_matrix, sp.coo_matrix)


def _reconstructor(cls: type, base: type, state: Any) -> Any:
    # copyreg._reconstructor is how protocol 0/1 pickles create new-style instances; it may only
    # create the classes this module already allows.
    allowed = issubclass(cls, ChumpyNode) or cls in _SAFE_CLASSES
    if not allowed or base is not object or state is not None:
        raise UnsafePickleError(f"copyreg._reconstructor({cls!r}, {base!r}) is not allowed")
    return cls.__new__(cls)


def _allowed_globals() -> dict[tuple[str, str], Any]:
    table = _numpy_globals() | _scipy_globals()
    for builtins_name in ("builtins", "__builtin__"):
        table[(builtins_name, "set")] = set
        table[(builtins_name, "frozenset")] = frozenset
        table[(builtins_name, "object")] = object
        table[(builtins_name, "bytes")] = _empty_bytes
    for copyreg_name in ("copyreg", "copy_reg"):
        table[(copyreg_name, "_reconstructor")] = _reconstructor
    table[("_codecs", "encode")] = _encode_latin1
    table[("collections", "OrderedDict")] = OrderedDict
    table[("torch._utils", "_rebuild_tensor_v2")] = _rebuild_tensor
    table[("torch.storage", "_load_from_bytes")] = _storage_from_bytes
    return table


ALLOWED_GLOBALS: dict[tuple[str, str], Any] = _allowed_globals()
"""Every (module, name) a FLAME file may reference, besides the ``chumpy.*`` classes."""


class RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` over :data:`ALLOWED_GLOBALS`; chumpy classes become :class:`ChumpyNode`.

    Reads Python 2 pickles too (``encoding='latin1'``, as FLAME's own loaders do).
    """

    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        super().__init__(file, encoding="latin1")
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        # The base class maps Python 2 names (copy_reg, __builtin__) inside its own find_class,
        # so an override sees them raw and the table lists both spellings.
        if module == "chumpy" or module.startswith("chumpy."):
            return _chumpy_class(module, name)
        target = ALLOWED_GLOBALS.get((module, name))
        if target is None:
            raise UnsafePickleError(
                f"{self._source}: refused global {module}.{name}; a FLAME file may only hold numpy "
                "arrays, scipy.sparse matrices and chumpy arrays"
            )
        return target

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"{self._source}: refused persistent id {pid!r}")


def _unpickle(payload: bytes, source: str) -> Any:
    try:
        return RestrictedUnpickler(io.BytesIO(payload), source).load()
    except (UnsafePickleError, PickleFormatError) as exc:
        if str(exc).startswith(source):
            raise
        raise type(exc)(f"{source}: {exc}") from exc
    except Exception as exc:
        raise PickleFormatError(f"{source}: not a readable pickle ({type(exc).__name__}: {exc})") from exc


def _chumpy_term(node: ChumpyNode, term: str, where: str) -> Any:
    if term not in node.state:
        raise PickleFormatError(f"{where}: {node.kind} has no '{term}' in its pickled state")
    return node.state[term]


def _operand(value: Any, where: str) -> np.ndarray:
    return _evaluate(value, where) if isinstance(value, ChumpyNode) else np.asarray(value)


def _evaluate(node: ChumpyNode, where: str) -> np.ndarray:
    """The array a chumpy expression stands for (chumpy's compute_r for the kinds FLAME uses);
    ``node.state`` is already plain (see :func:`to_plain`)."""
    kind = node.kind
    if kind == "chumpy.ch.Ch":
        return _operand(_chumpy_term(node, "x", where), where)
    if kind in _CHUMPY_REORDER:
        source = _operand(_chumpy_term(node, "a", where), where)
        return _CHUMPY_REORDER[kind](source, node.state)
    if kind in _CHUMPY_BINARY:
        a = _operand(_chumpy_term(node, "a", where), where)
        b = _operand(_chumpy_term(node, "b", where), where)
        try:
            shape = np.broadcast_shapes(a.shape, b.shape)
        except ValueError as exc:
            raise PickleFormatError(f"{where}: {kind} of shapes {a.shape} and {b.shape} ({exc})") from exc
        if int(np.prod(shape)) > max(a.size, b.size):
            raise PickleFormatError(f"{where}: {kind} of shapes {a.shape} and {b.shape} would grow to {shape}")
        return np.asarray(_CHUMPY_BINARY[kind](a, b))
    raise PickleFormatError(f"{where}: chumpy expression {kind} cannot be evaluated without chumpy")


def _select(a: np.ndarray, state: dict[str, Any]) -> np.ndarray:
    picked = a.ravel()[np.asarray(state["idxs"])]
    shape = state.get("preferred_shape")
    return picked.reshape(shape) if shape is not None else picked


_CHUMPY_REORDER: dict[str, Callable[[np.ndarray, dict[str, Any]], np.ndarray]] = {
    "chumpy.reordering.Select": _select,
    "chumpy.reordering.Reshape": lambda a, state: a.reshape(state["newshape"]),
    "chumpy.reordering.transpose": lambda a, state: np.ascontiguousarray(np.transpose(a, state.get("axes"))),
}

_CHUMPY_BINARY: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "chumpy.ch_ops.add": np.add,
    "chumpy.ch_ops.subtract": np.subtract,
    "chumpy.ch_ops.multiply": np.multiply,
}


def _is_torch_tensor(value: Any) -> bool:
    return type(value).__module__.startswith("torch") and hasattr(value, "detach")


_ATOMS = (str, bytes, int, float, complex, bool, type(None), np.generic)


class _Plainer:
    """One :func:`to_plain` walk: a memo (shared references are converted once, so the result
    keeps the sharing), a depth bound, a refusal of cycles and a bound on the expanded size."""

    def __init__(self, root: str) -> None:
        self.root = root
        self.memo: dict[int, tuple[Any, int]] = {}
        self.active: set[int] = set()

    def _error(self, where: str, text: str) -> PickleFormatError:
        inner = where[len(self.root):] if where.startswith(self.root) else where
        if len(inner) > 80:
            inner = f"{inner[:40]}...{inner[-30:]}"
        return PickleFormatError(f"{self.root}: {text}" + (f" (at {inner})" if inner else ""))

    def convert(self, value: Any, where: str, depth: int = 0) -> tuple[Any, int]:
        """The plain form of ``value`` and how many objects it expands to."""
        if isinstance(value, _ATOMS):
            return value, 1
        if depth > MAX_DEPTH:
            raise self._error(where, f"nested deeper than {MAX_DEPTH} levels")
        key = id(value)
        if key in self.active:
            raise self._error(where, "the structure refers to itself (a cycle)")
        if key not in self.memo:
            self.active.add(key)
            try:
                self.memo[key] = self._convert(value, where, depth + 1)
            finally:
                self.active.discard(key)
        return self.memo[key]

    def _items(self, pairs: Any, where: str, depth: int) -> tuple[list[tuple[Any, Any]], int]:
        out, total = [], 1
        for label, item in pairs:
            plain, count = self.convert(item, f"{where}[{label!r}]", depth)
            total += count
            if total > MAX_ITEMS:
                raise self._error(where, f"the structure expands to more than {MAX_ITEMS} items")
            out.append((label, plain))
        return out, total

    def _convert(self, value: Any, where: str, depth: int) -> tuple[Any, int]:
        if isinstance(value, PickledArray):
            if value.array is None:
                raise self._error(where, "numpy array without its data (no BUILD state)")
            return self.convert(value.array, where, depth)
        if isinstance(value, PickledDtype):
            return value.dtype, 1
        if isinstance(value, ChumpyNode):
            return self._chumpy(value, where, depth)
        if _is_torch_tensor(value):
            return value.detach().cpu().numpy(), 1
        if isinstance(value, np.ndarray):
            if value.dtype != object:
                return value, 1
            items, total = self._items(enumerate(value.ravel()), where, depth)
            flat = np.empty(value.size, dtype=object)
            for i, item in items:
                flat[i] = item
            return flat.reshape(value.shape), total
        if sp.issparse(value):
            items, total = self._items(vars(value).items(), where, depth)
            vars(value).update(items)
            return value, total
        if isinstance(value, dict):
            items, total = self._items(value.items(), where, depth)
            return type(value)(items) if isinstance(value, OrderedDict) else dict(items), total
        if isinstance(value, (list, tuple, set, frozenset)):
            items, total = self._items(enumerate(value), where, depth)
            return type(value)(item for _, item in items), total
        return value, 1

    def _chumpy(self, node: ChumpyNode, where: str, depth: int) -> tuple[Any, int]:
        items, total = self._items(node.state.items(), where, depth)
        plain = object.__new__(type(node))
        plain.args, plain.state = node.args, dict(items)
        try:
            return _evaluate(plain, where), total
        except PickleFormatError as exc:
            log.warning("%s", exc)
            return plain, total


def to_plain(value: Any, where: str) -> Any:
    """``value`` with chumpy expressions evaluated, torch tensors turned into numpy arrays and
    pickled arrays into the validated ndarrays they hold.

    Dicts, lists and tuples are converted item by item. A chumpy kind that cannot be evaluated
    is left as its :class:`ChumpyNode` (with a warning), so a file whose unused keys hold
    exotic expressions still loads; :func:`require_array` turns such a node into an error.
    Cycles, nesting deeper than :data:`MAX_DEPTH` and structures that expand to more than
    :data:`MAX_ITEMS` objects raise :class:`PickleFormatError` naming ``where``.
    """
    return _Plainer(where).convert(value, where)[0]


def _rebuilt_sparse(matrix: sp.spmatrix, where: str) -> sp.csc_matrix:
    # A matrix restored by BUILD holds whatever attributes its (maybe very old) scipy pickled;
    # rebuilding from the raw arrays lets this scipy check them.
    try:
        if matrix.format in ("csc", "csr"):
            rebuilt = type(matrix)((matrix.data, matrix.indices, matrix.indptr), shape=matrix.shape)
            rebuilt.check_format(full_check=True)
        else:
            rebuilt = sp.coo_matrix((matrix.data, (matrix.row, matrix.col)), shape=matrix.shape)
    except (AttributeError, ValueError, TypeError) as exc:
        raise PickleFormatError(f"{where}: inconsistent sparse matrix ({exc})") from exc
    return sp.csc_matrix(rebuilt)


def require_array(value: Any, where: str) -> np.ndarray | sp.spmatrix:
    """``value`` as a numpy array or scipy.sparse matrix, or a :class:`PickleFormatError`."""
    if isinstance(value, ChumpyNode):
        return np.asarray(_evaluate(value, where))
    if sp.issparse(value):
        return _rebuilt_sparse(value, where)
    if isinstance(value, (np.ndarray, np.generic, list, tuple, int, float)):
        array = np.asarray(value) if not isinstance(value, np.ndarray) else value
        if array.dtype.kind not in PLAIN_KINDS:
            raise PickleFormatError(f"{where}: expected a numeric array, found dtype {array.dtype}")
        return array
    raise PickleFormatError(f"{where}: expected an array, found {type(value).__name__}")


def loads(payload: bytes, source: str = "<bytes>") -> Any:
    """Restricted unpickling of ``payload``, then :func:`to_plain`."""
    return to_plain(_unpickle(payload, source), source)


def load_pickle(path: str | Path) -> Any:
    """Restricted unpickling of a FLAME-format pickle (``generic_model.pkl``, ``flame2023.pkl``,
    ``FLAME_masks.pkl``), with chumpy evaluated to numpy."""
    path = Path(path)
    return loads(_read(path), str(path))


def _read(path: Path) -> bytes:
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise PickleFormatError(f"{path}: {size} bytes, more than the {MAX_FILE_BYTES} a FLAME file may have")
        return path.read_bytes()
    except OSError as exc:
        raise PickleFormatError(f"{path}: cannot be read ({exc.strerror or exc})") from exc


def _npy_header(data: bytes, source: str) -> tuple[dict[str, Any], int]:
    """The header dict of an .npy file and the byte offset of its payload."""
    if not data.startswith(NPY_MAGIC) or len(data) < 10:
        raise PickleFormatError(f"{source}: not an .npy file (magic {data[:6]!r})")
    major = data[6]
    if major == 1:
        (length,), start = struct.unpack("<H", data[8:10]), 10
    elif major in (2, 3):
        (length,), start = struct.unpack("<I", data[8:12]), 12
    else:
        raise PickleFormatError(f"{source}: .npy format version {major} is not supported")
    text = data[start : start + length].decode("utf8" if major == 3 else "latin1")
    try:
        header = ast.literal_eval(text)
    except (ValueError, SyntaxError) as exc:
        raise PickleFormatError(f"{source}: unreadable .npy header {text!r}") from exc
    if not isinstance(header, dict) or {"descr", "fortran_order", "shape"} - set(header):
        raise PickleFormatError(f"{source}: .npy header {text!r} lacks descr / fortran_order / shape")
    return header, start + length


def load_npy(path: str | Path) -> Any:
    """An .npy file without ``allow_pickle``: object payloads go through the restricted unpickler.

    FLAME's ``landmark_embedding.npy`` is a 0-d object array holding a dict; such a file returns
    the dict itself. Plain numeric files return their array.
    """
    path = Path(path)
    data = _read(path)
    header, offset = _npy_header(data, str(path))
    try:
        dtype = np.dtype(header["descr"])
    except TypeError as exc:
        raise PickleFormatError(f"{path}: .npy dtype {header['descr']!r} ({exc})") from exc
    if dtype.kind == "O":
        array = loads(data[offset:], str(path))
    elif dtype.kind in PLAIN_KINDS and dtype.fields is None and dtype.subdtype is None:
        try:
            array = _array_from_bytes(data[offset:], dtype, tuple(header["shape"]), bool(header["fortran_order"]), "")
        except PickleFormatError as exc:
            raise PickleFormatError(f"{path}{exc}") from exc
    else:
        raise PickleFormatError(f"{path}: .npy dtype {dtype} is not a plain numeric / bool dtype")
    if isinstance(array, np.ndarray) and array.dtype == object and array.shape == ():
        return array.item()
    return array

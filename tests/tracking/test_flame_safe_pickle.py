from __future__ import annotations

import marshal
import os
import pickle
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from tracking.flame.safe_pickle import (
    ChumpyNode,
    PickleFormatError,
    UnsafePickleError,
    load_npy,
    load_pickle,
    loads,
    require_array,
)


class _RunsCommand:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _CarriesCode:
    def __reduce__(self):
        return (marshal.loads, (marshal.dumps(compile("1 + 1", "<payload>", "eval")),))


class _Evaluates:
    def __reduce__(self):
        return (eval, ("1 + 1",))


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_round_trip_arrays_and_sparse(tmp_path: Path, protocol: int) -> None:
    regressor = sp.random(5, 40, density=0.2, format="csc", random_state=0)
    data = {"v_template": np.random.default_rng(0).normal(size=(40, 3)),
            "f": np.arange(12, dtype=np.uint32).reshape(4, 3),
            "J_regressor": regressor, "bs_style": "lbs", "ids": [1, 2, 3]}
    path = tmp_path / "model.pkl"
    path.write_bytes(pickle.dumps(data, protocol=protocol))
    out = load_pickle(path)
    assert set(out) == set(data)
    np.testing.assert_array_equal(out["v_template"], data["v_template"])
    np.testing.assert_array_equal(out["f"], data["f"])
    assert out["f"].dtype == np.uint32
    assert out["bs_style"] == "lbs" and out["ids"] == [1, 2, 3]
    matrix = require_array(out["J_regressor"], "J_regressor")
    assert isinstance(matrix, sp.csc_matrix)
    np.testing.assert_array_equal(matrix.toarray(), regressor.toarray())


def test_refuses_os_system_and_runs_nothing(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "generic_model.pkl"
    path.write_bytes(pickle.dumps({"v_template": _RunsCommand(marker)}, protocol=2))
    with pytest.raises(UnsafePickleError) as info:
        load_pickle(path)
    message = str(info.value)
    assert str(path) in message
    assert f"{os.system.__module__}.system" in message  # posix.system on Linux
    assert not marker.exists()


def test_refuses_builtins_eval(tmp_path: Path) -> None:
    path = tmp_path / "flame2023.pkl"
    path.write_bytes(pickle.dumps([_Evaluates()], protocol=4))
    with pytest.raises(UnsafePickleError, match=r"builtins\.eval"):
        load_pickle(path)


def test_refuses_python2_eval_and_code_objects() -> None:
    with pytest.raises(UnsafePickleError, match=r"__builtin__\.eval"):
        loads(b"c__builtin__\neval\n(S'1+1'\ntR.", "py2.pkl")
    with pytest.raises(UnsafePickleError, match=r"marshal\.loads"):
        loads(pickle.dumps(_CarriesCode(), protocol=2), "code.pkl")


def test_refuses_reconstructor_of_foreign_class() -> None:
    stream = b"ccopy_reg\n_reconstructor\n(cos\nsystem\nc__builtin__\nobject\nNtR."
    with pytest.raises(UnsafePickleError, match=r"os\.system"):
        loads(stream, "x.pkl")


def test_refuses_non_latin1_codec() -> None:
    with pytest.raises(UnsafePickleError, match=r"codec\.pkl: .*rot13"):
        loads(b"c_codecs\nencode\n(Vabc\nVrot13\ntR.", "codec.pkl")


def test_chumpy_ch_becomes_ndarray(chumpy_pickle, chumpy_ch, fragment) -> None:
    shapedirs = np.random.default_rng(1).normal(size=(7, 3, 4))
    stream = chumpy_pickle({"shapedirs": chumpy_ch(shapedirs), "f": fragment(np.arange(6).reshape(2, 3))})
    out = loads(stream, "generic_model.pkl")
    assert isinstance(out["shapedirs"], np.ndarray)
    np.testing.assert_array_equal(out["shapedirs"], shapedirs)
    np.testing.assert_array_equal(out["f"], np.arange(6).reshape(2, 3))


def test_chumpy_with_numpy1_names(chumpy_pickle, chumpy_ch) -> None:
    array = np.linspace(0, 1, 12).reshape(4, 3)
    stream = chumpy_pickle({"v_template": chumpy_ch(array)})
    assert b"numpy._core.multiarray" in stream
    old = stream.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    np.testing.assert_array_equal(loads(old, "old.pkl")["v_template"], array)


def test_chumpy_expressions(chumpy_pickle, chumpy_ch, chumpy_node, fragment) -> None:
    base = np.arange(24.0).reshape(2, 3, 4)
    idxs = np.array([5, 0, 7, 3, 11, 2])
    select = chumpy_node("chumpy.reordering", "Select", {
        "a": chumpy_ch(base), "idxs": fragment(idxs), "preferred_shape": fragment((3, 2)),
    })
    transpose = chumpy_node("chumpy.reordering", "transpose", {"a": chumpy_ch(base), "axes": fragment((2, 0, 1))})
    added = chumpy_node("chumpy.ch_ops", "add", {"a": chumpy_ch(base), "b": fragment(np.float64(1.5))})
    reshaped = chumpy_node("chumpy.reordering", "Reshape", {"a": chumpy_ch(base), "newshape": fragment((6, 4))})
    out = loads(chumpy_pickle({"s": select, "t": transpose, "p": added, "r": reshaped}), "ops.pkl")
    np.testing.assert_array_equal(out["s"], base.ravel()[idxs].reshape(3, 2))
    np.testing.assert_array_equal(out["t"], base.transpose(2, 0, 1))
    np.testing.assert_array_equal(out["p"], base + 1.5)
    np.testing.assert_array_equal(out["r"], base.reshape(6, 4))


def test_unsupported_chumpy_kind_errors_only_when_needed(chumpy_pickle, chumpy_ch, chumpy_node) -> None:
    exotic = chumpy_node("chumpy.linalg", "Inv", {"a": chumpy_ch(np.eye(3))})
    out = loads(chumpy_pickle({"J": exotic, "v": chumpy_ch(np.ones((2, 3)))}), "generic_model.pkl")
    assert isinstance(out["J"], ChumpyNode) and out["J"].kind == "chumpy.linalg.Inv"
    np.testing.assert_array_equal(out["v"], np.ones((2, 3)))
    with pytest.raises(PickleFormatError, match=r"generic_model\.pkl: J.*chumpy\.linalg\.Inv"):
        require_array(out["J"], "generic_model.pkl: J")


def test_torch_tensors_become_numpy() -> None:
    data = {"dynamic_lmk_faces_idx": torch.arange(6).reshape(2, 3), "full": np.ones(3)}
    out = loads(pickle.dumps(data, protocol=2), "deca.npy")
    assert isinstance(out["dynamic_lmk_faces_idx"], np.ndarray)
    np.testing.assert_array_equal(out["dynamic_lmk_faces_idx"], np.arange(6).reshape(2, 3))


def test_npy_with_pickled_dict(tmp_path: Path) -> None:
    embedding = {"full_lmk_faces_idx": np.arange(68)[None], "full_lmk_bary_coords": np.full((1, 68, 3), 1 / 3)}
    container = np.empty((), dtype=object)
    container[()] = embedding
    path = tmp_path / "landmark_embedding.npy"
    np.save(path, container, allow_pickle=True)
    out = load_npy(path)
    assert set(out) == set(embedding)
    np.testing.assert_array_equal(out["full_lmk_faces_idx"], embedding["full_lmk_faces_idx"])


def test_npy_plain_array_and_fortran(tmp_path: Path) -> None:
    array = np.asfortranarray(np.arange(12.0).reshape(3, 4))
    path = tmp_path / "plain.npy"
    np.save(path, array)
    np.testing.assert_array_equal(load_npy(path), array)


def test_npy_with_malicious_payload_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    container = np.empty((), dtype=object)
    container[()] = {"full_lmk_faces_idx": _RunsCommand(marker)}
    path = tmp_path / "landmark_embedding.npy"
    np.save(path, container, allow_pickle=True)
    with pytest.raises(UnsafePickleError, match="landmark_embedding.npy"):
        load_npy(path)
    assert not marker.exists()


def test_garbage_is_a_format_error(tmp_path: Path) -> None:
    path = tmp_path / "FLAME_masks.pkl"
    path.write_bytes(b"not a pickle at all")
    with pytest.raises(PickleFormatError, match="FLAME_masks.pkl"):
        load_pickle(path)
    npy = tmp_path / "landmark_embedding.npy"
    npy.write_bytes(b"\x93NUMPY\x09\x00")
    with pytest.raises(PickleFormatError, match="landmark_embedding.npy"):
        load_npy(npy)


_RECONSTRUCT = np.empty(0).__reduce__()[0]


class _ForgedDtype:
    """Pickles as numpy.dtype('V8') whose BUILD state declares an object field with flags cleared."""

    def __reduce__(self):
        state = (3, "|", None, ("a",), {"a": (np.dtype(object), 0)}, 8, 1, 0)
        return (np.dtype, ("V8", False, True), state)


class _ForgedArray:
    """Pickles as an ndarray of the forged dtype whose raw bytes would be read as object pointers."""

    def __reduce__(self):
        return (_RECONSTRUCT, (np.ndarray, (0,), b"b"), (1, (1,), _ForgedDtype(), False, b"\0" * 8))


def test_forged_object_dtype_is_refused_before_any_element() -> None:
    with pytest.raises(UnsafePickleError, match=r"forged\.pkl: .*dtype"):
        loads(pickle.dumps({"v_template": _ForgedArray()}, protocol=2), "forged.pkl")


def test_dtype_state_with_cleared_flags_is_refused() -> None:
    class _ObjectWithoutFlags:
        def __reduce__(self):
            return (np.dtype, ("O8", False, True), (3, "|", None, None, None, -1, -1, 0))

    with pytest.raises(UnsafePickleError, match=r"flags\.pkl: .*dtype"):
        loads(pickle.dumps([_ObjectWithoutFlags()], protocol=2), "flags.pkl")


@pytest.mark.parametrize("protocol", [2, 5])
def test_structured_arrays_are_refused(protocol: int) -> None:
    structured = np.zeros(3, dtype=[("a", "<f8"), ("b", "<i4")])
    with pytest.raises(UnsafePickleError, match=r"struct\.pkl: .*dtype"):
        loads(pickle.dumps({"f": structured}, protocol=protocol), "struct.pkl")


def test_require_array_refuses_structured_and_string_arrays() -> None:
    for value in (np.zeros(2, dtype=[("a", "f8")]), np.array(["x", "y"])):
        with pytest.raises(PickleFormatError, match="model.pkl: f"):
            require_array(value, "model.pkl: f")


@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_plain_numeric_and_bool_arrays_round_trip(protocol: int) -> None:
    data = {"b": np.array([True, False]), "i": np.arange(6, dtype=">i4").reshape(2, 3),
            "u": np.arange(4, dtype=np.uint8), "c": np.array([1 + 2j]), "s": np.float32(2.5),
            "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)), "empty": np.zeros((0, 3))}
    out = loads(pickle.dumps(data, protocol=protocol), "plain.pkl")
    for key, value in data.items():
        np.testing.assert_array_equal(out[key], value)
        assert np.asarray(out[key]).dtype == np.asarray(value).dtype


def test_array_with_short_raw_data_is_refused() -> None:
    class _Short:
        def __reduce__(self):
            return (_RECONSTRUCT, (np.ndarray, (0,), b"b"), (1, (4,), np.dtype("f8"), False, b"\0" * 8))

    with pytest.raises(PickleFormatError, match="short.pkl"):
        loads(pickle.dumps([_Short()], protocol=2), "short.pkl")


def test_self_referencing_structures_name_the_file(chumpy_pickle, chumpy_node) -> None:
    loop: list = []
    loop.append(loop)
    table: dict = {}
    table["self"] = table
    for value in (loop, table):
        with pytest.raises(PickleFormatError, match=r"cycle\.pkl: .*refers to itself"):
            loads(pickle.dumps(value, protocol=2), "cycle.pkl")
    # A chumpy node whose operand is the node itself (BUILD after the memo PUT).
    node = b"cchumpy.ch_ops\nadd\n)\x81q\x07}(X\x01\x00\x00\x00ah\x07X\x01\x00\x00\x00bK\x01ub"
    with pytest.raises(PickleFormatError, match=r"cycle\.pkl: .*refers to itself"):
        loads(chumpy_pickle({"v": node}), "cycle.pkl")


def test_deep_nesting_names_the_file() -> None:
    stream = b"\x80\x02" + b"]" * 100_000 + b"a" * 99_999 + b"."
    with pytest.raises(PickleFormatError, match=r"deep\.pkl: .*nested deeper"):
        loads(stream, "deep.pkl")


def test_billion_laughs_fails_fast() -> None:
    # Ten lists, each holding the previous one ten times: 10**10 leaves from a few hundred bytes.
    stream = b"\x80\x02K\x00q\x00"
    for level in range(1, 11):
        stream += b"]q" + bytes([level]) + b"(" + (b"h" + bytes([level - 1])) * 10 + b"e0"
    stream += b"h\x0a."
    assert len(stream) < 300
    start = time.perf_counter()
    with pytest.raises(PickleFormatError, match=r"laughs\.pkl: .*items"):
        loads(stream, "laughs.pkl")
    assert time.perf_counter() - start < 5.0

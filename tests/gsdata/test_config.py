from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Literal

import pytest

from gsdata.config import (
    add_arguments,
    cli_overrides,
    config_fields,
    field_docs,
    load_file,
    params_hash,
    resolve,
    runtime_field,
    to_mapping,
)
from gsdata.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Inner:
    lr: float = 0.01
    """Learning rate."""


@dataclasses.dataclass(frozen=True)
class Example:
    steps: int = 100
    """Optimiser steps per frame."""
    mode: Literal["fast", "exact"] = "fast"
    """Which solver to use."""
    use_gpu: bool = False
    """Use the GPU backend when present."""
    cameras: tuple[str, ...] = ()
    """Cameras to use (all when empty)."""
    weights: Path | None = None
    """Where the model weights are."""
    inner: Inner = Inner()
    """Nested optimiser settings."""
    workers: int = runtime_field(4)
    """Threads (does not change the result)."""


def test_field_docs_are_read_from_source():
    docs = field_docs(Example)
    assert docs["steps"] == "Optimiser steps per frame."
    assert docs["workers"] == "Threads (does not change the result)."
    assert field_docs(Inner) == {"lr": "Learning rate."}


def test_toml_and_yaml_give_the_same_config(tmp_path):
    (tmp_path / "a.toml").write_text('[track]\nsteps = 5\nmode = "exact"\ncameras = ["c1", "c2"]\n'
                                     '[track.inner]\nlr = 0.5\n')
    (tmp_path / "a.yaml").write_text("track:\n  steps: 5\n  mode: exact\n  cameras: [c1, c2]\n  inner:\n    lr: 0.5\n")
    a = resolve(Example, [("a.toml", load_file(tmp_path / "a.toml"))], "track", {})
    b = resolve(Example, [("a.yaml", load_file(tmp_path / "a.yaml"))], "track", {})
    assert a == b == Example(steps=5, mode="exact", cameras=("c1", "c2"), inner=Inner(lr=0.5))


def test_unknown_key_and_wrong_type_name_file_and_key(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[track]\nstepz = 5\n")
    with pytest.raises(ConfigError, match=r"bad.toml \[track\].*stepz"):
        resolve(Example, [(str(f), load_file(f))], "track", {})
    f.write_text('[track]\nsteps = "many"\n')
    with pytest.raises(ConfigError, match=r"bad.toml \[track\]\.steps: expected an integer"):
        resolve(Example, [(str(f), load_file(f))], "track", {})
    f.write_text('[track]\nmode = "slow"\n')
    with pytest.raises(ConfigError, match=r"mode: expected one of 'fast', 'exact'"):
        resolve(Example, [(str(f), load_file(f))], "track", {})


def test_invalid_file_syntax_is_reported(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("[track\n")
    with pytest.raises(ConfigError, match="x.toml: not valid TOML"):
        load_file(f)
    (tmp_path / "x.ini").write_text("a = 1")
    with pytest.raises(ConfigError, match="must end in"):
        load_file(tmp_path / "x.ini")


def test_cli_flags_override_files_and_cover_every_field():
    parser = argparse.ArgumentParser()
    add_arguments(parser, Example)
    help_text = parser.format_help()
    for name in ("--steps", "--mode", "--use-gpu", "--cameras", "--weights", "--inner.lr", "--workers"):
        assert name in help_text
    assert "Optimiser steps per frame. (default: 100)" in " ".join(help_text.split())
    args = parser.parse_args(["--steps", "7", "--no-use-gpu", "--cameras", "a,b", "--inner.lr", "0.2"])
    cli = cli_overrides(args)
    cfg = resolve(Example, [("f", {"track": {"steps": 3, "use_gpu": True}})], "track", cli)
    assert cfg == Example(steps=7, use_gpu=False, cameras=("a", "b"), inner=Inner(lr=0.2))


def test_params_hash_ignores_runtime_fields():
    assert params_hash(Example()) == params_hash(Example(workers=16))
    assert params_hash(Example()) != params_hash(Example(steps=101))
    assert params_hash(Example()) != params_hash(Example(inner=Inner(lr=0.02)))
    assert "workers" not in to_mapping(Example(), cached_only=True)


def test_every_field_needs_a_default():
    @dataclasses.dataclass
    class NoDefault:
        x: int

    with pytest.raises(TypeError, match="needs one"):
        config_fields(NoDefault)

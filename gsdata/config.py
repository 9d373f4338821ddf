"""Typed stage configs: dataclasses whose fields carry docstrings.

A config field is documented by a string literal right below it, as in VHAP's configs::

    @dataclass
    class MatteConfig:
        threshold: float = 0.1
        \"\"\"Colour distance (linear RGB) above which a pixel counts as foreground.\"\"\"

The same class gives the CLI flags (``--threshold``), the TOML/YAML section, the saved
effective config and the part of a step's cache key that its params contribute.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import enum
import functools
import hashlib
import inspect
import json
import textwrap
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

from gsdata.errors import ConfigError

NOT_CACHED = "gsdata_not_cached"


def runtime_field(default: Any, **kwargs: Any) -> Any:
    """A field that changes how a step runs but not what it writes (left out of cache keys)."""
    return dataclasses.field(default=default, metadata={NOT_CACHED: True}, **kwargs)


@dataclasses.dataclass(frozen=True)
class ConfigField:
    """One field of a config class, with everything the CLI and the loaders need."""

    name: str
    type: Any
    default: Any
    doc: str
    cached: bool


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring below each field of a dataclass, read from its source (base classes too)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object or not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body
        for stmt, following in zip(body, body[1:] + [None]):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                docs[stmt.target.id] = inspect.cleandoc(following.value.value)
    return docs


@functools.cache
def config_fields(cls: type) -> tuple[ConfigField, ...]:
    """The fields of a config dataclass, with resolved types, defaults and docs."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    fields = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{cls.__name__}.{f.name} has no default; every config field needs one")
        fields.append(
            ConfigField(
                name=f.name,
                type=hints[f.name],
                default=default,
                doc=docs.get(f.name, ""),
                cached=not f.metadata.get(NOT_CACHED, False),
            )
        )
    return tuple(fields)


def _is_optional(tp: Any) -> tuple[bool, Any]:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return True, args[0]
    return False, tp


def type_name(tp: Any) -> str:
    """A short human name for a field type, for errors and --help."""
    optional, inner = _is_optional(tp)
    if optional:
        return f"{type_name(inner)} or none"
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (tuple, list):
        args = [a for a in get_args(tp) if a is not Ellipsis]
        return f"list of {type_name(args[0])}" if args else "list"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    names = {Path: "a path", int: "an integer", float: "a number", str: "a string", bool: "true or false"}
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def coerce(tp: Any, value: Any, where: str) -> Any:
    """Convert a loaded or typed-in value to the field type, or raise ConfigError naming `where`."""
    optional, inner = _is_optional(tp)
    if value is None or (optional and isinstance(value, str) and value.lower() in ("none", "null")):
        if optional:
            return None
        raise ConfigError(f"{where}: expected {type_name(tp)}, got none")
    tp = inner
    origin = get_origin(tp)
    try:
        if dataclasses.is_dataclass(tp):
            if isinstance(value, tp):
                return value
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: expected a table of {tp.__name__} fields, got {value!r}")
            return from_mapping(tp, value, where)
        if origin is Literal:
            choices = get_args(tp)
            if value in choices:
                return value
            raise ConfigError(f"{where}: expected {type_name(tp)}, got {value!r}")
        if origin in (tuple, list):
            args = [a for a in get_args(tp) if a is not Ellipsis]
            if isinstance(value, str):
                value = [v for v in value.split(",") if v.strip()]
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{where}: expected {type_name(tp)}, got {value!r}")
            elem = args[0] if args else Any
            items = [coerce(elem, v, f"{where}[{i}]") if elem is not Any else v for i, v in enumerate(value)]
            return tuple(items) if origin is tuple else items
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            return tp(value)
        if tp is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on", "0", "false", "no", "off"):
                return value.lower() in ("1", "true", "yes", "on")
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        if tp is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ConfigError(f"{where}: expected an integer, got {value!r}")
            return int(value)
        if tp is float:
            if isinstance(value, bool):
                raise ConfigError(f"{where}: expected a number, got {value!r}")
            return float(value)
        if tp is str:
            if not isinstance(value, str):
                raise ConfigError(f"{where}: expected a string, got {value!r}")
            return value
        if tp is Path:
            return Path(value)
        if tp is Any:
            return value
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: expected {type_name(tp)}, got {value!r}") from exc
    raise TypeError(f"{where}: unsupported config field type {tp!r}")


def from_mapping(cls: type, mapping: dict[str, Any], source: str) -> Any:
    """Build a config from a loaded table; unknown keys and wrong types name `source` and the key."""
    known = {f.name: f for f in config_fields(cls)}
    unknown = sorted(set(mapping) - set(known))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) {', '.join(unknown)} for {cls.__name__}; "
            f"known keys: {', '.join(sorted(known))}"
        )
    values = {name: coerce(known[name].type, value, f"{source}.{name}") for name, value in mapping.items()}
    return cls(**values)


def override(config: Any, changes: dict[str, Any], source: str) -> Any:
    """A copy of `config` with dotted-name changes applied (``{"fit.lr": 0.1}``)."""
    nested: dict[str, dict[str, Any]] = {}
    flat: dict[str, Any] = {}
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            flat[key] = value
    known = {f.name: f for f in config_fields(type(config))}
    for head, sub in nested.items():
        if head not in known or not dataclasses.is_dataclass(known[head].type):
            raise ConfigError(f"{source}: {head!r} is not a nested table of {type(config).__name__}")
        flat[head] = override(getattr(config, head), sub, f"{source}.{head}")
    for key in flat:
        if key not in known:
            raise ConfigError(
                f"{source}: unknown key {key!r} for {type(config).__name__}; "
                f"known keys: {', '.join(sorted(known))}"
            )
    values = {k: v if dataclasses.is_dataclass(v) else coerce(known[k].type, v, f"{source}.{k}")
              for k, v in flat.items()}
    return dataclasses.replace(config, **values)


def to_mapping(config: Any, cached_only: bool = False) -> dict[str, Any]:
    """A plain, JSON- and TOML-ready table of the config's values."""
    out: dict[str, Any] = {}
    for f in config_fields(type(config)):
        if cached_only and not f.cached:
            continue
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            value = to_mapping(value, cached_only)
        elif isinstance(value, enum.Enum):
            value = value.value
        elif isinstance(value, Path):
            value = str(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def params_hash(config: Any) -> str:
    """Hash of the fields that change what a step writes (the params part of a cache key)."""
    return mapping_hash(to_mapping(config, cached_only=True))


def mapping_hash(mapping: dict[str, Any]) -> str:
    """SHA-256 of a config table (key order ignored)."""
    text = json.dumps(mapping, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def load_file(path: Path) -> dict[str, Any]:
    """Read a TOML or YAML config file into a table of sections."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc.strerror}") from exc
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            raise ConfigError(f"{path}: config files must end in .toml, .yaml or .yml")
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{path}: not valid {path.suffix[1:].upper()}: {exc}") from exc
    except Exception as exc:  # yaml.YAMLError and friends
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a table of sections at the top level")
    return data


def dump_toml(sections: dict[str, Any]) -> str:
    """TOML text of nested tables (None values are left out: TOML has no null)."""
    import tomli_w

    def drop_none(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: drop_none(v) for k, v in value.items() if v is not None}
        return value

    return tomli_w.dumps(drop_none(sections))


def _flag(prefix: str, name: str) -> str:
    return "--" + (prefix + name).replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser, cls: type, prefix: str = "", dest_prefix: str = "cfg:") -> None:
    """Add one flag per config field (nested dataclasses as ``--outer.inner``) to `parser`.

    Every flag defaults to None so that only what the user typed overrides the loaded config.
    """
    group = parser.add_argument_group(f"{cls.__name__} options" if not prefix else f"{prefix[:-1]} options")
    for f in config_fields(cls):
        _, inner = _is_optional(f.type)
        dest = dest_prefix + prefix + f.name
        if dataclasses.is_dataclass(inner):
            add_arguments(parser, inner, prefix=f"{prefix}{f.name}.", dest_prefix=dest_prefix)
            continue
        default_text = json.dumps(to_mapping_value(f.default))
        help_text = f"{f.doc or 'undocumented'} (default: {default_text})".replace("%", "%%")
        if inner is bool:
            group.add_argument(_flag(prefix, f.name), dest=dest, action=argparse.BooleanOptionalAction,
                               default=None, help=help_text)
            continue
        kwargs: dict[str, Any] = {"dest": dest, "default": None, "help": help_text}
        if get_origin(inner) is Literal:
            kwargs["choices"] = [str(c) for c in get_args(inner)]
        elif isinstance(inner, type) and issubclass(inner, enum.Enum):
            kwargs["choices"] = [m.value for m in inner]
        if "choices" not in kwargs:
            kwargs["metavar"] = _metavar(inner)
        group.add_argument(_flag(prefix, f.name), **kwargs)


def to_mapping_value(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return to_mapping(value)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple):
        return list(value)
    return value


def _metavar(tp: Any) -> str:
    if get_origin(tp) in (tuple, list):
        args = [a for a in get_args(tp) if a is not Ellipsis]
        return f"{_metavar(args[0]) if args else 'X'},..."
    return {int: "INT", float: "NUM", str: "TEXT", Path: "PATH"}.get(tp, "VALUE")


def cli_overrides(namespace: argparse.Namespace, dest_prefix: str = "cfg:") -> dict[str, Any]:
    """The dotted-name changes the user typed, from a namespace filled by add_arguments."""
    return {
        key[len(dest_prefix):]: value
        for key, value in vars(namespace).items()
        if key.startswith(dest_prefix) and value is not None
    }


def resolve(cls: type, sources: list[tuple[str, dict[str, Any]]], section: str | list[str],
            cli: dict[str, Any]) -> Any:
    """Defaults, then each (source, file-sections) in order, each section in order (a stage's,
    then its step's), then CLI changes: the effective config."""
    config = cls()
    names = [section] if isinstance(section, str) else list(dict.fromkeys(section))
    for source, data in sources:
        for name in names:
            table = data.get(name)
            if table is None:
                continue
            if not isinstance(table, dict):
                raise ConfigError(f"{source}: [{name}] must be a table of settings")
            config = override(config, _flatten(table), f"{source} [{name}]")
    if cli:
        config = override(config, cli, "command line")
    return config


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out

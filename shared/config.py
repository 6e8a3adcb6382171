"""Configs to and from plain data and files: one way in for config files, flags and the wire.

The project's configs are frozen dataclasses, nested, that validate themselves in
`__post_init__`. Here they become plain data (dicts, lists, str, int, float, bool, None) that JSON,
TOML and msgpack can carry, and come back typed: lists become tuples, ints are accepted where
floats are expected (bools are not numbers), and every mistake is a ValueError naming the field's
full dotted path, e.g. "learner.gamma must be a number, got 'high'".

TOML has no null: a field whose value is None can only be left out of a TOML file (it then takes
its default); JSON files can say null.

A field's documentation is the comment after it in the class (continued on the comment lines
right below), or else the comment lines right above it: `field_docs` reads them, so that the
command line's help is the config's own text and the two cannot drift.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import json
import textwrap
import tokenize
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: no TOML reader in the standard library
    tomllib = None

T = TypeVar("T")
_LEAVES = (str, int, float, bool, type(None))


class _Mismatch(ValueError):
    """A value of the wrong type at `path`; unions use it to tell their own mismatch from a nested one."""

    def __init__(self, path: str, expected: str, value: Any) -> None:
        super().__init__(f"{path} must be {expected}, got {value!r}")
        self.path = path


def to_dict(config: Any) -> dict:
    """A config as nested plain data: dataclasses become dicts and tuples become lists."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"to_dict needs a dataclass instance, got {config!r}")
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return to_dict(value)
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if not isinstance(value, _LEAVES):
        raise TypeError(f"config values must be plain data or dataclasses, got {type(value).__name__}: {value!r}")
    return value


def from_dict(cls: type[T], data: Mapping, path: str = "") -> T:
    """Build `cls` from plain data; missing fields take their defaults.

    A nested config that is given only in part starts from the field's own default: with
    {"task": {"done_signal": False}} an ExperimentConfig keeps its training cap of 200 steps.
    `path` is the dotted location of `data` inside the whole config, used in error messages.
    The config's own `__post_init__` checks run as usual and their errors propagate.
    """
    if not isinstance(data, Mapping):
        raise _Mismatch(path or "the config", f"a table of {cls.__name__} fields", data)
    hints = _field_types(cls)
    _check_known(data, hints, path)
    defaults = _nested_defaults(cls)
    values = {}
    for name, value in data.items():
        if name in defaults and isinstance(value, Mapping):
            values[name] = merge(defaults[name], value, _join(path, name))
        else:
            values[name] = _convert(hints[name], value, _join(path, name))
    return cls(**values)


def merge(config: T, overrides: Mapping, path: str = "") -> T:
    """`config` with the fields in `overrides` replaced ("config file, then flags").

    A nested config given a mapping is merged field by field, so {"learner": {"gamma": 0.7}}
    keeps every other learner setting. Values are plain data or already typed values.
    """
    hints = _field_types(type(config))
    _check_known(overrides, hints, path)
    changes = {}
    for name, value in overrides.items():
        field_type, field_path = hints[name], _join(path, name)
        if dataclasses.is_dataclass(field_type) and isinstance(value, Mapping):
            changes[name] = merge(getattr(config, name), value, field_path)
        else:
            changes[name] = _convert(field_type, value, field_path)
    return dataclasses.replace(config, **changes)


def load_config_file(cls: type[T], path: str | Path) -> T:
    """Read `cls` from a .json or .toml file; errors name the file and the field."""
    path = Path(path)
    try:
        return from_dict(cls, _read_table(path))
    except ValueError as error:
        raise ValueError(f"config file {path}: {error}") from error


def _read_table(path: Path) -> Any:
    suffix = path.suffix.lower()
    if suffix == ".json":
        return json.loads(path.read_text(encoding="utf-8"))
    if suffix == ".toml":
        if tomllib is None:
            raise ValueError("reading TOML needs Python 3.11 or newer (tomllib); use a .json config instead")
        return tomllib.loads(path.read_text(encoding="utf-8"))
    raise ValueError(f"config files must end in .json or .toml, got {path.name!r}")


def _field_types(cls: type) -> dict[str, Any]:
    """Resolved annotations of the init fields (modules use `from __future__ import annotations`)."""
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(f"expected a dataclass type, got {cls!r}")
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def _nested_defaults(cls: type) -> dict[str, Any]:
    """The default values of the fields that hold configs themselves."""
    defaults = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return {name: value for name, value in defaults.items() if dataclasses.is_dataclass(value)}


def _check_known(data: Mapping, hints: Mapping[str, Any], path: str) -> None:
    for key in data:
        if key not in hints:
            raise ValueError(f"unknown config field {_join(path, str(key))!r}; known: {', '.join(hints)}")


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _convert(tp: Any, value: Any, path: str) -> Any:
    """`value` as an instance of the annotation `tp`, or a ValueError naming `path`."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return value if isinstance(value, tp) else from_dict(tp, value, path)
    if origin in (typing.Union, types.UnionType):
        return _convert_union(tp, value, path)
    if origin is tuple:
        return _convert_tuple(tp, value, path)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp is type(None):
        if value is None:
            return None
    else:
        raise TypeError(f"{path}: config annotation {tp!r} is not supported")
    raise _Mismatch(path, _describe(tp), value)


def _convert_union(tp: Any, value: Any, path: str) -> Any:
    """The first alternative that fits; a nested error (inside a list, say) is more useful than ours."""
    errors = []
    for arm in typing.get_args(tp):
        try:
            return _convert(arm, value, path)
        except ValueError as error:
            errors.append(error)
    nested = [e for e in errors if not (isinstance(e, _Mismatch) and e.path == path)]
    if nested:
        raise nested[0]
    raise _Mismatch(path, _describe(tp), value)


def _convert_tuple(tp: Any, value: Any, path: str) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise _Mismatch(path, _describe(tp), value)
    args = typing.get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        args = (args[0],) * len(value)
    elif len(args) != len(value):
        raise _Mismatch(path, _describe(tp), value)
    return tuple(_convert(arm, v, f"{path}[{i}]") for i, (arm, v) in enumerate(zip(args, value)))


def _describe(tp: Any) -> str:
    """An annotation in words, for error messages."""
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string", type(None): "null"}
    if tp in names:
        return names[tp]
    if dataclasses.is_dataclass(tp):
        return f"a table of {tp.__name__} fields"
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}"
        if len(set(args)) == 1:
            return f"a list of {len(args)} {_plural(args[0])}"
        return f"a list of ({', '.join(_describe(a) for a in args)})"
    return " or ".join(_describe(a) for a in args)


def _plural(tp: Any) -> str:
    plurals = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}
    return plurals.get(tp, f"items ({_describe(tp)})")


def field_docs(cls: type) -> dict[str, str]:
    """Each field's documentation (see the module docstring); a subclass's own overrides its base's."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            docs.update(_own_field_docs(klass))
    return docs


_TOOL_COMMENTS = ("noqa", "fmt:", "type:")


@functools.cache
def _own_field_docs(cls: type) -> dict[str, str]:
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # no source (a frozen install): no help texts, nothing else changes
        return {}
    comments = {
        token.start[0]: token.string.lstrip("#").strip()
        for token in tokenize.generate_tokens(io.StringIO(source).readline)
        if token.type == tokenize.COMMENT and not token.string.lstrip("#").strip().startswith(_TOOL_COMMENTS)
    }
    lines = source.splitlines()

    def comment_only(number: int) -> bool:
        return number in comments and lines[number - 1].lstrip().startswith("#")

    body = ast.parse(source).body[0].body
    fields = [
        (n.target.id, n.lineno, n.end_lineno)
        for n in body
        if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)
    ]
    docs, used = {}, set()
    for name, first, last in fields:
        own = [n for n in range(first, last + 1) if n in comments]
        if own:  # the comment after the field, and its continuation lines
            below = last + 1
            while comment_only(below):
                own.append(below)
                below += 1
        else:  # the comment lines right above it
            above = first - 1
            while comment_only(above) and above not in used:
                own.insert(0, above)
                above -= 1
        used.update(own)
        docs[name] = " ".join(comments[n] for n in own)
    return docs

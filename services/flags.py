"""Command-line flags derived from the config dataclasses, so that the two cannot drift.

A flag's type comes from the field's annotation, its help from the field's documentation (the
comment beside it in the class: `ctxnav.config.field_docs`) and the default it shows from the
dataclass. Every derived flag defaults to None, "not given": the values come from the dataclass
defaults, then a config file (`--service-config` for a service, `--config` for the experiment),
then the flags given, so a default lives in exactly one place.

- `add_config_flags(parser, Config)`: a flag per field of a service's (or the cluster's) config;
  `config_from_flags(Config, args)` builds it back.
- `Flag` / `add_path_flags`: hand-picked flags for fields deep in a nested config (`--gamma` is
  `learner.gamma` of the ExperimentConfig), with a parser where the text is not the plain type;
  `path_overrides` turns the given ones into the nested overrides `ctxnav.config.merge` takes.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ctxnav.config import field_docs, load_config_file, merge

SERVICE_CONFIG = "service_config"  # the dest of --service-config


def _plain_type(tp: Any) -> tuple[Any, bool]:
    """(the annotation without None, whether None was allowed)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        arms = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(arms) == 1:
            return arms[0], len(arms) < len(typing.get_args(tp))
    return tp, False


def _argparse_kwargs(tp: Any, where: str) -> dict:
    tp, _ = _plain_type(tp)
    if tp is bool:
        return {"action": argparse.BooleanOptionalAction}
    if typing.get_origin(tp) is tuple:
        item = typing.get_args(tp)[0]
        return {"nargs": "*", "type": item}
    if tp in (int, float, str):
        return {"type": tp}
    raise TypeError(f"{where}: no flag type for annotation {tp!r}: give the Flag a parser")


def _shown(value: Any) -> str | None:
    """A default as the help shows it; None: nothing to show (the documentation says what None means)."""
    if value is None:
        return None
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return " ".join(map(str, value)) or "none"
    return str(value)


def _help(doc: str, default: Any) -> str:
    """The field's documentation and its default, for argparse (which formats help with %)."""
    shown = _shown(default)
    text = doc if shown is None else f"{doc} (default: {shown})" if doc else f"default: {shown}"
    return text.replace("%", "%%")


def _flag_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_config_flags(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    names: Mapping[str, str] | None = None,
    file_flag: bool = True,
) -> None:
    """A flag per field of the config dataclass `cls` (`names` renames some: {"episodes_per_pair":
    "--episodes"}), and with `file_flag` a --service-config to read the whole config from a file."""
    names = names or {}
    docs, hints, default = field_docs(cls), typing.get_type_hints(cls), cls()
    if file_flag:
        parser.add_argument(
            "--service-config",
            dest=SERVICE_CONFIG,
            metavar="FILE",
            help=f"a {cls.__name__} as .json or .toml (the flags given override it)",
        )
    for f in dataclasses.fields(cls):
        parser.add_argument(
            names.get(f.name, _flag_name(f.name)),
            dest=f.name,
            default=None,
            help=_help(docs.get(f.name, ""), getattr(default, f.name)),
            **_argparse_kwargs(hints[f.name], f"{cls.__name__}.{f.name}"),
        )


def config_from_flags(cls: type, args: argparse.Namespace, **values: Any) -> Any:
    """`cls` from its defaults, then the --service-config file (if any), then the flags given, then `values`."""
    path = getattr(args, SERVICE_CONFIG, None)
    base = load_config_file(cls, path) if path else cls()
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if getattr(args, f.name, None) is not None}
    return merge(base, {**given, **values})


@dataclass(frozen=True)
class Flag:
    """A flag for the field at `path` (dotted, e.g. "learner.gamma") of a nested config."""

    flag: str  # e.g. "--gamma"
    path: str
    parse: Callable[[str], Any] | None = None  # text -> value, where the text is not the field's plain type
    nargs: str | None = None  # for `parse`: "+" to parse each of several values
    choices: Sequence[str] | None = None
    help: str | None = None  # instead of the field's documentation (where the flag means more than the field)

    @property
    def dest(self) -> str:
        return self.flag.lstrip("-").replace("-", "_")

    def under(self, prefix: str) -> Flag:
        """The same flag for the field at `prefix.path` (the world's flags inside the experiment's)."""
        return dataclasses.replace(self, path=f"{prefix}.{self.path}")


def _field_at(cls: type, default: Any, path: str) -> tuple[Any, str, Any]:
    """(annotation, documentation, default value) of the field at `path` below `cls`."""
    *parents, leaf = path.split(".")
    for name in parents:
        cls, default = typing.get_type_hints(cls)[name], getattr(default, name)
    return typing.get_type_hints(cls)[leaf], field_docs(cls).get(leaf, ""), getattr(default, leaf)


def add_path_flags(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    root: type,
    flags: Sequence[Flag],
    root_default: Any = None,
) -> None:
    """The `flags` for fields of `root` (its defaults shown from `root_default`, else `root()`)."""
    root_default = root() if root_default is None else root_default
    for flag in flags:
        tp, doc, default = _field_at(root, root_default, flag.path)
        if flag.parse is not None:
            kwargs: dict = {"type": flag.parse, **({"nargs": flag.nargs} if flag.nargs else {})}
        else:
            kwargs = _argparse_kwargs(tp, f"{root.__name__}.{flag.path}")
        if flag.choices is not None:
            kwargs["choices"] = flag.choices
        parser.add_argument(flag.flag, dest=flag.dest, default=None, help=_help(flag.help or doc, default), **kwargs)


def path_overrides(args: argparse.Namespace, flags: Sequence[Flag]) -> dict:
    """The flags given, as nested overrides for `ctxnav.config.merge`."""
    overrides: dict = {}
    for flag in flags:
        value = getattr(args, flag.dest, None)
        if value is None:
            continue
        node = overrides
        *parents, leaf = flag.path.split(".")
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return overrides

"""Node settings: one frozen dataclass per node is the single source of its command-line options,
of the keys a launch file's `args` may give it, and of their defaults and help texts.

    @dataclass(frozen=True, kw_only=True)
    class TrackerNodeConfig(NodeSettings):
        name: str = setting("tracker", "node name on the bus")
        mode: str = setting("default", "tracker mode", choices=("default", "reference"))

A field's flag is `--` + its name with dashes (`eos_from` -> `--eos-from`), its type comes from
the annotation (`str`, `int`, `float`, `bool` -> `--x / --no-x`, `X | None`), and a field holding
another frozen dataclass (the ego_motion node's KISS-ICP settings) contributes that dataclass's
fields as flags of their own, flat. `add_arguments` builds the parser, `from_namespace` the
config, `from_mapping` checks a launch file's `args` (unknown key or value of the wrong type ->
an error naming the key) and `to_arguments` turns a config back into the flags that differ from
the defaults (what the launcher passes to the node's process).
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from dataclasses import MISSING, dataclass, field
from typing import Any

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def setting(
    default: Any = MISSING,
    help: str = "",
    *,
    choices: tuple | None = None,
    metavar: str | None = None,
    node_list: bool = False,
):
    """A config field with its help text (and allowed values); no default = a required option.
    `node_list`: a comma-separated list of node names (in a launch file, a replicated node's name
    there stands for all its replicas)."""
    metadata = {"help": help, "choices": choices, "metavar": "NODES" if node_list else metavar, "node_list": node_list}
    if isinstance(default, (list, dict, set)):
        raise TypeError("settings are immutable: use a tuple or a comma-separated string")
    return field(default=default, metadata=metadata)


def nested(cls: type):
    """A field holding a frozen dataclass of settings whose own fields become flags."""
    return field(default_factory=cls, metadata={"nested": True})


@dataclass(frozen=True, kw_only=True)
class NodeSettings:
    """What every node takes: its name on the bus and the hub endpoint (the launcher sets both),
    and whether its bus endpoint traces the hops of its messages (pipeline.bus.HopTrace)."""

    name: str = setting("node", "node name on the bus")
    endpoint: str = setting(DEFAULT_ENDPOINT, "hub endpoint to connect to")
    trace: bool = setting(
        False, "time each hop of every message (receive, decode, work, encode, put); p50/p99 in the final health"
    )


LAUNCHER_SET = ("name", "endpoint")  # passed by the launcher itself, never in a launch file's args


@dataclass(frozen=True)
class _Option:
    path: tuple[str, ...]  # field names from the top config down to this field
    field: dataclasses.Field
    kind: type  # str, int, float or bool
    optional: bool  # None allowed

    @property
    def flag(self) -> str:
        return "--" + self.path[-1].replace("_", "-")

    @property
    def key(self) -> str:
        return self.path[-1]


def _options(cls: type, prefix: tuple[str, ...] = ()) -> list[_Option]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("nested"):
            out += _options(hints[f.name], (*prefix, f.name))
            continue
        kind, optional = _scalar(hints[f.name], cls, f.name)
        out.append(_Option((*prefix, f.name), f, kind, optional))
    keys = [o.key for o in out]
    clash = sorted({k for k in keys if keys.count(k) > 1})
    if clash:
        raise TypeError(f"{cls.__name__}: settings named twice: {', '.join(clash)}")
    return out


def _scalar(hint, cls: type, name: str) -> tuple[type, bool]:
    args = typing.get_args(hint) if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union else ()
    optional = type(None) in args
    kinds = [a for a in args if a is not type(None)] if args else [hint]
    if len(kinds) != 1 or kinds[0] not in (str, int, float, bool):
        raise TypeError(f"{cls.__name__}.{name}: a setting is str, int, float or bool (optionally | None), not {hint}")
    return kinds[0], optional


def _default(option: _Option) -> Any:
    f = option.field
    return f.default if f.default is not MISSING else MISSING


def add_arguments(parser: argparse.ArgumentParser, cls: type) -> None:
    """One option per setting of `cls`, with its help text and default."""
    for option in _options(cls):
        meta, default = option.field.metadata, _default(option)
        shown = "" if default is MISSING else f" (default: {default})"
        kwargs: dict[str, Any] = {"help": f"{meta.get('help', '')}{shown}", "dest": option.key}
        if option.kind is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs["type"] = option.kind
            if meta.get("choices"):
                kwargs["choices"] = meta["choices"]
            if meta.get("metavar"):
                kwargs["metavar"] = meta["metavar"]
        if default is MISSING:
            kwargs["required"] = True
        else:
            kwargs["default"] = default
        parser.add_argument(option.flag, **kwargs)


def from_namespace(cls: type, namespace: argparse.Namespace):
    """The config of parsed arguments (as `add_arguments` declared them)."""
    return _build(cls, vars(namespace))


def _build(cls: type, values: dict[str, Any]):
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.metadata.get("nested"):
            kwargs[f.name] = _build(hints[f.name], values)
        elif f.name in values:
            kwargs[f.name] = values[f.name]
    return cls(**kwargs)


def from_mapping(cls: type, mapping: dict[str, Any], where: str):
    """A launch file's `args` of a node as its config: unknown keys and values of the wrong type
    raise ValueError naming `where` and the key."""
    options = {o.key: o for o in _options(cls)}
    values = {}
    for key, value in mapping.items():
        if key in LAUNCHER_SET:
            raise ValueError(f"{where}: '{key}' is set by the launcher, not in args")
        option = options.get(key)
        if option is None:
            allowed = ", ".join(k for k in options if k not in LAUNCHER_SET)
            raise ValueError(f"{where}: unknown key '{key}' (allowed: {allowed})")
        values[key] = _convert(option, value, f"{where}.{key}")
    missing = [k for k, o in options.items() if _default(o) is MISSING and k not in values]
    if missing:
        raise ValueError(f"{where}: missing required key(s) {', '.join(missing)}")
    try:
        return _build(cls, values)
    except ValueError as exc:  # a config's own check of its values (__post_init__)
        raise ValueError(f"{where}: {exc}") from None


def _convert(option: _Option, value: Any, where: str) -> Any:
    if value is None:
        if option.optional:
            return None
        raise ValueError(f"{where}: must not be empty")
    if isinstance(value, (list, tuple)) and option.kind is str:
        value = ",".join(map(str, value))
    kind = option.kind
    if kind is bool and not isinstance(value, bool):
        raise ValueError(f"{where}: must be true or false, found {value!r}")
    if kind is not bool and isinstance(value, bool):
        raise ValueError(f"{where}: must be {kind.__name__}, found {value!r}")
    try:
        converted = kind(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: must be {kind.__name__}, found {value!r}") from None
    if kind is int and isinstance(value, float) and value != converted:
        raise ValueError(f"{where}: must be a whole number, found {value!r}")
    choices = option.field.metadata.get("choices")
    if choices and converted not in choices:
        raise ValueError(f"{where}: must be one of {', '.join(map(str, choices))}, found {value!r}")
    return converted


def node_list_keys(cls: type) -> dict[str, Any]:
    """The settings of `cls` that list node names (declared with `node_list=True`), with their defaults."""
    return {o.key: _default(o) for o in _options(cls) if o.field.metadata.get("node_list")}


def changed(config) -> dict[str, Any]:
    """The settings of `config` (flattened) that are required or differ from their defaults,
    launcher-set ones left out: what a process needs to be given to have this config."""
    required = {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if _is_required(f)}
    defaults = _flat(type(config)(**required))
    return {
        key: value
        for key, value in _flat(config).items()
        if key not in LAUNCHER_SET and (key in required or defaults[key] != value)
    }


def _is_required(f: dataclasses.Field) -> bool:
    return f.default is MISSING and f.default_factory is MISSING


def _flat(config) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        out.update(_flat(value) if f.metadata.get("nested") else {f.name: value})
    return out


def to_arguments(values: dict[str, Any]) -> list[str]:
    """Flags for settings given by key (a launch file's args or `changed(config)`)."""
    argv = []
    for key, value in values.items():
        flag = "--" + key.replace("_", "-")
        if value is True:
            argv.append(flag)
        elif value is False:
            argv.append("--no-" + key.replace("_", "-"))
        elif value is not None:
            argv += [flag, ",".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)]
    return argv


def _option(cls: type, key: str) -> _Option:
    return next(o for o in _options(cls) if o.key == key)


def default_of(cls: type, key: str) -> Any:
    """The default of one setting of `cls` (what a command's option left None stands for)."""
    return _default(_option(cls, key))


def add_argument_from(parser: argparse.ArgumentParser, cls: type, key: str, flag: str | None = None) -> None:
    """An option of a command that sets one node setting (`mot3d run --mode` -> the tracker's
    `mode`): its help, type and choices from the setting; default None = the node's default."""
    option = _option(cls, key)
    meta, default = option.field.metadata, _default(option)
    kwargs: dict[str, Any] = {"default": None, "help": f"{meta.get('help', '')} (default: {default})"}
    if option.kind is bool:
        kwargs["action"] = argparse.BooleanOptionalAction
    else:
        kwargs["type"] = option.kind
        kwargs["choices"] = meta.get("choices")
    parser.add_argument(flag or option.flag, **kwargs)

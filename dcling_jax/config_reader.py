"""The one reader of typed configs: a YAML mapping becomes a frozen dataclass, every value checked against its
field's type. The training config (`training.config.TrainConfig`), its datasets (`data.config.DatasetSpec`) and
model architectures (`models.config.NomadConfig`, also as stored beside checkpoints) are all read here.

Errors name the dotted key: an unknown or misspelt key gives the closest valid key (`unknown key
'datasets.recon.end_slak'; did you mean 'datasets.recon.end_slack'?`), a wrong type the key, the value and the
type expected (`lr: expected a number, got 'fast'`). dacite and pydantic read dataclasses as well, but neither
suggests the closest key, so the project keeps this small module.

Types understood: bool, int (an integral float is accepted), float (PyYAML reads `1e-4`, without a dot, as a
string; it is accepted), str, `X | None`, `tuple[X, ...]` and fixed tuples (from lists), `dict[str, X]`, and
nested dataclasses (an instance of the field's dataclass, or of one in its union, is taken as it is). In a
`dict[str, D]` whose dataclass D has a `name` field, each entry's key is its name (`datasets: {recon: {...}}`
gives a DatasetSpec named recon).
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

from dcling_jax.errors import UserError


class ConfigError(UserError, ValueError):
    """A config file or mapping that cannot be used as it is; the message names the key and the fix."""


def read_yaml(path: str | Path) -> dict:
    """The top-level mapping of a YAML config file (an empty file is an empty mapping)."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot read the config: {err}") from None
    return dict(expect_mapping({} if raw is None else raw, str(path)))


def read(cls, values: Mapping, where: str = "", extra_keys: Sequence[str] = (), retired: Mapping[str, str] = {}):
    """`cls(**values)` with every value converted to its field's type. `where` is the dotted key of `values` in
    the whole config (for messages); `extra_keys` are keys the caller handles itself (offered as suggestions);
    `retired` maps keys that are known but not used to the reason, which replaces the spelling suggestion."""
    values = expect_mapping(values, where)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise _unknown_key(key, list(fields) + list(extra_keys), where, retired)
        kwargs[key] = _coerce(hints[key], value, join(where, key))
    missing = [
        name
        for name, f in fields.items()
        if name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{where or 'the config'}: missing required key(s) {missing}")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}" if where else str(err)) from None


def read_entries(tp, value, where: str) -> dict:
    """A mapping of entries of type `tp` (a `dict[str, tp]` field), each entry's key its `name` when `tp` is a
    dataclass with a `name` field."""
    has_name = dataclasses.is_dataclass(tp) and "name" in {f.name for f in dataclasses.fields(tp)}
    out = {}
    for key, entry in expect_mapping(value, where).items():
        key, here = str(key), join(where, str(key))
        if has_name:
            entry = dict(expect_mapping(entry, here))
            if entry.setdefault("name", key) != key:
                raise ConfigError(f"{here}.name: '{entry['name']}' differs from the entry's key '{key}'")
        out[key] = _coerce(tp, entry, here)
    return out


def check_choice(key: str, value: str, choices: Sequence[str]) -> None:
    """Raise naming the closest choice unless `value` is one of `choices`."""
    if value not in choices:
        close = difflib.get_close_matches(value, list(choices), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(f"{key}: '{value}' is not one of {list(choices)}{hint}")


def apply_override(raw: dict, override: str, prefix: Mapping[str, str] = {}) -> None:
    """Set `dotted.key=value` (the value read as YAML) in `raw`, making the mappings on the way. A first part
    found in `prefix` is put under that key first (`context_size=2` -> `model.context_size`)."""
    key, sep, text = override.partition("=")
    if not sep or not key:
        raise ConfigError(f"override '{override}' is not of the form key=value")
    parts = key.strip().split(".")
    if parts[0] in prefix:
        parts = [prefix[parts[0]], *parts]
    target = raw
    for part in parts[:-1]:
        child = target.get(part)
        if child is None:
            child = target[part] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"override '{override}': '{part}' is not a mapping")
        target = child
    try:
        target[parts[-1]] = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"override '{override}': the value is not valid YAML: {err}") from None


def join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def expect_mapping(value, where: str) -> Mapping:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where or 'the config'}: expected a mapping, got {type(value).__name__} {value!r}")
    return value


def _unknown_key(key, valid: Sequence[str], where: str, retired: Mapping[str, str]) -> ConfigError:
    name = join(where, str(key))
    if key in retired:
        return ConfigError(f"key '{name}' is not used here: {retired[key]}; remove it")
    close = difflib.get_close_matches(str(key), valid, n=1)
    hint = f"did you mean '{join(where, close[0])}'?" if close else f"valid keys are {sorted(valid)}"
    return ConfigError(f"unknown key '{name}'; {hint}")


def _coerce(tp, value, where: str):
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(value) and type(value) in (args if origin in (typing.Union, types.UnionType) else (tp,)):
        return value  # read already (a caller that reads a nested part itself: the method's model config)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(inner, value, where)
    if dataclasses.is_dataclass(tp):
        return read(tp, value, where)
    if origin is dict:
        return read_entries(args[1], value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        integral = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        if isinstance(value, bool) or not integral:
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{where}: no rule to read a value of type {tp}")

"""Strict loading of the project's TOML files (vehicle profiles, scenarios, gains).

Every file that crosses a process boundary (the vehicle profile is read by the
simulator and by the outer loop; gain files by the batch and the live runs) is
checked here the same way, before anything runs: an unknown key, a missing key,
a wrong type, a non-finite number or a value outside its range stops with a
ConfigError naming the file and the dotted key. Nothing is silently defaulted.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Union


class ConfigError(ValueError):
    """A configuration file cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class Num:
    """A number, or a vector of `length` numbers, each within [lo, hi]."""

    lo: float
    hi: float
    length: int | None = None  # None: a scalar
    integer: bool = False


@dataclass(frozen=True)
class Text:
    """A string, optionally one of a fixed set."""

    choices: tuple[str, ...] | None = None


@dataclass(frozen=True)
class Flag:
    """A boolean."""


@dataclass(frozen=True)
class OptionalTable:
    """A table that may be left out (then None); when present it is checked against `schema`."""

    schema: Mapping[str, Any]


@dataclass(frozen=True)
class TextTable:
    """A table whose keys are the file's own (checked by whoever reads it), each value a string."""


Schema = Mapping[str, Union[Num, Text, Flag, OptionalTable, TextTable, "Mapping[str, Any]"]]


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or unparsable file is a ConfigError."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (IsADirectoryError, PermissionError) as exc:
        raise ConfigError(f"{path}: cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not valid TOML: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def check(table: Mapping[str, Any], schema: Schema, where: str, prefix: str = "") -> dict[str, Any]:
    """Validate `table` against `schema`; return plain values (vectors as tuples).

    `where` names the file in error messages; `prefix` is the dotted path so far. Every missing key is named
    at once (a file written for an earlier version lacks all its later keys, not one), as is every unknown
    one; a wrong value stops at the first.
    """
    missing: list[str] = []
    unknown: list[str] = []
    out = _check(table, schema, where, prefix, missing, unknown)
    problems = []
    if missing:
        problems.append(f"missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    if unknown:
        problems.append(f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}")
    if problems:
        raise ConfigError(f"{where}: {'; '.join(problems)}")
    return out


def _check(table: Mapping[str, Any], schema: Schema, where: str, prefix: str, missing: list, unknown: list):
    unknown += [f"{prefix}{k}" for k in sorted(set(table) - set(schema))]
    out: dict[str, Any] = {}
    for key, spec in schema.items():
        name = f"{prefix}{key}"
        if isinstance(spec, OptionalTable):
            if key not in table:
                out[key] = None
                continue
            spec = spec.schema
        if key not in table:
            missing.append(name)
            continue
        value = table[key]
        if isinstance(spec, TextTable):
            if not isinstance(value, Mapping) or not all(isinstance(v, str) for v in value.values()):
                raise ConfigError(f"{where}: {name} must be a table of strings")
            out[key] = dict(value)
        elif isinstance(spec, Mapping):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}: {name} must be a table")
            out[key] = _check(value, spec, where, f"{name}.", missing, unknown)
        elif isinstance(spec, Num):
            out[key] = _check_num(value, spec, where, name)
        elif isinstance(spec, Text):
            if not isinstance(value, str):
                raise ConfigError(f"{where}: {name} must be a string")
            if spec.choices is not None and value not in spec.choices:
                raise ConfigError(f"{where}: {name} = {value!r} is not one of {list(spec.choices)}")
            out[key] = value
        elif isinstance(spec, Flag):
            if not isinstance(value, bool):
                raise ConfigError(f"{where}: {name} must be true or false")
            out[key] = value
        else:  # a schema bug, not a user error
            raise TypeError(f"bad schema entry for {name}: {spec!r}")
    return out


def _check_num(value: Any, spec: Num, where: str, name: str) -> float | int | tuple:
    if spec.length is None:
        return _scalar(value, spec, where, name)
    if not isinstance(value, list) or len(value) != spec.length:
        raise ConfigError(f"{where}: {name} must be a list of {spec.length} numbers")
    return tuple(_scalar(v, spec, where, f"{name}[{i}]") for i, v in enumerate(value))


def _scalar(value: Any, spec: Num, where: str, name: str) -> float | int:
    # bool is an int in Python; a flag where a number belongs is a mistake.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: {name} must be a number")
    if spec.integer and not isinstance(value, int):
        raise ConfigError(f"{where}: {name} must be a whole number")
    if not math.isfinite(value):
        raise ConfigError(f"{where}: {name} is not finite ({value})")
    if not spec.lo <= value <= spec.hi:
        raise ConfigError(f"{where}: {name} = {value} is outside [{spec.lo}, {spec.hi}]")
    return int(value) if spec.integer else float(value) + 0.0   # + 0.0: -0.0 is 0.0 (a range of -0.0 is no range)


def load(path: str | Path, schema: Schema) -> dict[str, Any]:
    """Load and validate a whole file against `schema`."""
    return check(load_toml(path), schema, str(path))

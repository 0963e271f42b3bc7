"""What every law module declares, once: its gains (file schema and compiled record from one list), its
memory, its kernel, its command kind, its default gain set, its linearization.

A law module exports one `SPEC = LawSpec(...)`; outer_loop.laws builds the
registry from the four, and everything else (the live process, the batch
loop's dispatch, the tuner, tools.study.stability, the experiment's default
columns) reads the registry instead of naming laws.

A gain is declared by its key in the gain file, its range (bridge.config.Num)
and what it becomes in the record the kernel reads: by default one field of
the same name (a list becomes an array); `fields` renames or splits it
(mass_bounds_kg -> mass_lo, mass_hi), `to_record` converts it (sigma ->
1/sigma^2), and `fields=()` keeps it out of the record (what only the
memory's initialization reads). The record class is built here from that
list, with the law module as its home, so numba caches kernels typed on it.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from bridge.config import ConfigError, Num, Text, check, load_toml


@dataclass(frozen=True)
class Gain:
    key: str
    num: Num
    fields: tuple[str, ...] | None = None        # None: one field named as the key
    to_record: Callable[[Any], tuple] | None = None

    def record_fields(self) -> tuple[str, ...]:
        return (self.key,) if self.fields is None else self.fields

    def record_values(self, value) -> tuple:
        if self.fields == ():
            return ()
        if self.to_record is not None:
            return tuple(self.to_record(value))
        return (np.array(value, dtype=float) if isinstance(value, (list, tuple)) else value,)


class GainDeclaration:
    """A law's gains: `schema` checks a gain file, `record` is the NamedTuple its kernel reads."""

    def __init__(self, law: str, record_name: str, module: str, gains: list[Gain],
                 check_values: Callable[[dict, str], None] | None = None):
        self.law = law
        self.gains = tuple(gains)
        # vehicle: the profile (bridge/vehicles) the set was tuned for; outer-loop refuses it on another
        self.schema = {"law": Text((law,)), "name": Text(), "vehicle": Text(), "source": Text(),
                       **{g.key: g.num for g in gains}}
        self.record = collections.namedtuple(record_name, [f for g in gains for f in g.record_fields()],
                                             module=module)
        self._check_values = check_values

    def values(self, table: dict, where: str) -> dict:
        """A gain file's table (or the same as a dict), every key checked against its range."""
        v = check(table, self.schema, where)
        if self._check_values is not None:
            self._check_values(v, where)
        return v

    def load(self, path) -> dict:
        return self.values(load_toml(path), str(path))

    def to_record(self, values: dict):
        return self.record(*(x for g in self.gains for x in g.record_values(values[g.key])))


AXES = ("x", "y", "z", "psi")


@dataclass(frozen=True)
class AxisModel:
    """One axis of a law about zero error: its command is num(s)/den(s) (a1 s + a0 + a_int / s) applied to the
    axis's error as the estimator senses it (polynomials highest power first; tools.study.stability adds the
    sensing path and the vehicle). `case` names a variant (the GRNN's |H|^2 bounds), "" if there is one."""
    case: str
    num: tuple
    den: tuple
    a1: float
    a0: float
    a_int: float = 0.0   # an integral of the sensed coordinate (the PID's k_i)


@dataclass(frozen=True)
class AttitudeModel:
    """A direct law's attitude loop on one angle: torque = ff_num(s)/ff_den(s) eta_d - feedback(s) eta."""
    feedback: tuple
    ff_num: tuple
    ff_den: tuple


@dataclass(frozen=True)
class Linearization:
    """What tools.study.stability needs of a law. Normalized laws: axes x, y, z, psi (the command u per axis).
    Direct laws: axes x, y, z (x and y: the commanded tilt per unit error, the thrust's share in z) and
    the attitude loops (roll, pitch, yaw). `notes`: the law's own conditions, printed with its verdict."""
    axes: dict
    attitude: tuple = ()
    notes: tuple = ()


@dataclass(frozen=True)
class LawSpec:
    name: str
    kernel: Callable                 # compiled: (gains, memory, state, reference, dt, out) -> ok
    gains: GainDeclaration
    new_memory: Callable[[Any, dict, np.random.Generator], Any]   # (record, values, rng) -> memory
    command_kind: int                # common.NORMALIZED (u) or common.DIRECT (F, tau)
    default_gains: str               # the gain set flown when none is named (the paper's vehicle)
    linearization: Callable[[dict], Linearization]   # from the gain file's values (tools.study.stability)
    # compiled: memory -> the Frobenius norm of what the law adapts (its weights, its estimates; 0 for a fixed law),
    # logged by the batch flight so Proposition 1's boundedness can be checked flight by flight
    adapted_norm: Callable


def mass_inside_bounds(v: dict, where: str) -> None:
    lo, hi = v["mass_bounds_kg"]
    if not lo < v["mass_kg"] < hi:
        raise ConfigError(f"{where}: mass_kg must lie inside mass_bounds_kg")

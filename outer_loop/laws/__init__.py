"""Outer-loop laws: the registry and the object form the processes use.

Each law module exports one spec (outer_loop.laws.contract.LawSpec): its
compiled kernel with the contract in outer_loop.laws.common, its gains
declared once (the file schema and the kernel's record), its memory, its
command kind, its default gain set and its linearization. `LAWS` is the
registry: the paper's four, two like-for-like variants and a PID baseline; `Law` wraps one with its gains and memory: the batch
experiment hands `law.gains` and `law.memory` to its compiled loop
(outer_loop.laws.dispatch), the live process calls `law.step` - the same
code either way.
"""
from __future__ import annotations

import copy
import functools
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from bridge.config import ConfigError, load_toml
from bridge.kernel_watch import entry_point
from outer_loop.laws import amrc, amrc_embedded, annc, annc_embedded, ecpd, grnn, pid
from outer_loop.laws.common import DIRECT, NORMALIZED
from outer_loop.laws.contract import LawSpec

GAINS_DIR = Path(__file__).resolve().parent.parent / "gains"

# The paper's four in the order of its tables (the baseline first, the paper's law last), then the direct
# laws' position loops flown through the embedded attitude loop (the like-for-like comparison), then the PID
# baseline (ECPD with integral action: what GRNN's network adds beyond an integrator).
LAWS: dict[str, LawSpec] = {spec.name: spec for spec in (ecpd.SPEC, amrc.SPEC, annc.SPEC, grnn.SPEC,
                                                         amrc_embedded.SPEC, annc_embedded.SPEC, pid.SPEC)}
PAPER_SCHEMES = ("ecpd", "amrc", "annc", "grnn")


class NotFlownHere(ValueError):
    """A vehicle profile flies no gain set of this scheme (its outer_loop table says why)."""


def gains_for(profile, scheme: str) -> str:
    """The gain set `scheme` flies on a vehicle (bridge.vehicle_profile.VehicleProfile): the profile's
    [outer_loop.gains], else with law_defaults the law's own default set; NotFlownHere, with the profile's
    reason, otherwise. A profile naming a scheme no law registers is refused too: the registry is here."""
    fly = profile.values["outer_loop"]
    unknown = sorted(set(fly["gains"]) - set(LAWS))
    if unknown:
        raise NotFlownHere(f"{profile.path}: outer_loop.gains names {', '.join(unknown)}: no such law "
                           f"(outer_loop/laws registers {', '.join(LAWS)})")
    name = fly["gains"].get(scheme, LAWS[scheme].default_gains if fly["law_defaults"] else "")
    if not name:
        raise NotFlownHere(f"{scheme.upper()} is not flown on {profile.name}: {fly['refused_why']}")
    return name


def default_gain_sets() -> list[str]:
    """The gain set each of the paper's schemes flies when none is named, in the tables' order."""
    return [LAWS[name].default_gains for name in PAPER_SCHEMES]


class Command(NamedTuple):
    kind: int           # NORMALIZED (u) or DIRECT (F, tau)
    values: np.ndarray  # (4,)
    valid: bool         # False: do not fly it; use the failsafe


def gains_path(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    if "/" not in text and not text.endswith(".toml"):
        return GAINS_DIR / f"{text}.toml"
    return Path(text)


@functools.lru_cache(maxsize=64)
def _parsed(path: str, stamp: tuple[int, int]) -> dict:
    return load_toml(path)


def gain_table(path: Path) -> dict:
    """A gain file's table, parsed once per version of the file (a study builds a Law for every flight, and
    parsing was a fortieth of a batch flight); a copy, so the caller may change it."""
    try:
        st = path.stat()
    except OSError:
        return load_toml(path)   # says what is wrong with it
    return copy.deepcopy(_parsed(str(path), (st.st_mtime_ns, st.st_size)))


class Law:
    """A law with its gains and its adaptive memory; step() is pure given that memory.

    `gains`: a gain file (a name in outer_loop/gains or a path), or its table as a dict (a tuner's
    candidate: checked against the same schema, nothing written)."""

    def __init__(self, gains: str | Path | dict, rng: np.random.Generator):
        if isinstance(gains, dict):
            table, self.path = gains, f"<{gains.get('name', 'unnamed')} gains>"
        else:
            path = gains_path(gains)
            table, self.path = gain_table(path), str(path)
        kind = table.get("law")
        if not isinstance(kind, str) or kind not in LAWS:
            raise ConfigError(f"{self.path}: law = {kind!r} is not one of {sorted(LAWS)}")
        self.spec = LAWS[kind]
        self.values = self.spec.gains.values(table, self.path)
        self.gains = self.spec.gains.to_record(self.values)
        self.memory = self.spec.new_memory(self.gains, self.values, rng)
        self._entry = None

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def gain_set(self) -> str:
        return self.values["name"]

    @property
    def vehicle(self) -> str:
        """The vehicle profile the gain set was tuned for."""
        return self.values["vehicle"]

    @property
    def kernel(self) -> Callable:
        return self.spec.kernel

    @property
    def command_kind(self) -> int:
        return self.spec.command_kind

    def reset(self, rng: np.random.Generator) -> None:
        self.memory = self.spec.new_memory(self.gains, self.values, rng)

    def step(self, state: np.ndarray, reference: np.ndarray, dt: float) -> Command:
        out = np.zeros(4)
        # Contiguous float64 always: the cached specialization below was compiled for exactly that.
        args = (self.gains, self.memory, np.ascontiguousarray(state, dtype=float),
                np.ascontiguousarray(reference, dtype=float), float(dt), out)
        if self._entry is None:
            # numba's dispatcher re-types every argument on every call (tens of microseconds for these
            # named tuples of arrays); the live loop calls the compiled specialization directly.
            self._entry = entry_point(self.spec.kernel, args)
        ok = self._entry(*args)
        return Command(self.command_kind, out, bool(ok))


__all__ = ["Law", "LAWS", "PAPER_SCHEMES", "Command", "NORMALIZED", "DIRECT", "NotFlownHere", "default_gain_sets",
           "gains_for", "gains_path"]

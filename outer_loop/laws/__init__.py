"""Outer-loop laws: the registry and the object form the processes use.

Each law module supplies a gain schema/loader, a memory factory and a compiled
kernel with the contract in outer_loop.laws.common. `Law` wraps one: the batch
experiment hands `law.kernel`, `law.gains` and `law.memory` to its compiled
loop; the live process calls `law.step` - the same code either way.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from bridge.config import ConfigError, load_toml
from outer_loop.laws import amrc, annc, ecpd, grnn
from outer_loop.laws.common import DIRECT, NORMALIZED

GAINS_DIR = Path(__file__).resolve().parent.parent / "gains"


@dataclass(frozen=True)
class LawSpec:
    name: str
    kernel: Callable
    command_kind: int
    load_gains: Callable[[Any], tuple[Any, dict]]
    new_memory: Callable[[Any, dict, np.random.Generator], Any]


LAWS: dict[str, LawSpec] = {
    "ecpd": LawSpec("ecpd", ecpd.ecpd_step, NORMALIZED, ecpd.load_gains,
                    lambda g, v, rng: ecpd.new_memory(g)),
    "grnn": LawSpec("grnn", grnn.grnn_step, NORMALIZED, grnn.load_gains,
                    grnn.memory_from_file_values),
    "amrc": LawSpec("amrc", amrc.amrc_step, DIRECT, amrc.load_gains, amrc.new_memory),
    "annc": LawSpec("annc", annc.annc_step, DIRECT, annc.load_gains, annc.new_memory),
}


class Command(NamedTuple):
    kind: int           # NORMALIZED (u) or DIRECT (F, tau)
    values: np.ndarray  # (4,)
    valid: bool         # False: do not fly it; use the failsafe


def gains_path(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    if "/" not in text and not text.endswith(".toml"):
        return GAINS_DIR / f"{text}.toml"
    return Path(text)


class Law:
    """A law with its gains and its adaptive memory; step() is pure given that memory."""

    def __init__(self, gains_file: str | Path, rng: np.random.Generator):
        path = gains_path(gains_file)
        kind = load_toml(path).get("law")
        if not isinstance(kind, str) or kind not in LAWS:
            raise ConfigError(f"{path}: law = {kind!r} is not one of {sorted(LAWS)}")
        self.spec = LAWS[kind]
        self.path = str(path)
        self.gains, self.values = self.spec.load_gains(path)
        self.memory = self.spec.new_memory(self.gains, self.values, rng)
        self._entry = None

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def gain_set(self) -> str:
        return self.values["name"]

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
            ok = self.spec.kernel(*args)
            # numba's dispatcher re-types every argument on every call (tens of microseconds for these
            # named tuples of arrays); the live loop calls the compiled specialization directly.
            sig = tuple(self.spec.kernel.typeof_pyval(a) for a in args)
            self._entry = self.spec.kernel.overloads[sig].entry_point
        else:
            ok = self._entry(*args)
        return Command(self.command_kind, out, bool(ok))


__all__ = ["Law", "LAWS", "Command", "NORMALIZED", "DIRECT", "gains_path"]

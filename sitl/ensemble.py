"""A plant ensemble as data: named ranges over a base scenario, drawn per seed (docs/MODEL.md, "Ensembles").

An ensemble file (ensembles/*.toml) names a base scenario, the ensemble's own
seed, and ranges. Each range draws one number per draw and applies it to one
or more scenario keys:
- mode "value": the number is the key's value;
- mode "scale": each key's base value (a number or a vector) times the number;
- mode "com_offset": the number is a centre-of-mass offset [m] from the
  thrust centre in a direction drawn uniformly in the horizontal plane, and
  becomes the roll and pitch torque of bias.torque_nm the hover thrust makes
  about it (tau = (r_y F, -r_x F) with r the offset of the thrust centre from
  the centre of mass and F = m g of the draw's plant); its yaw torque stays.
Distributions: "uniform" or "log_uniform" between low and high.

A draw is named by its split and index: the training split is what a tuner
may see, the test split what a report scores on; the two never share a draw
(SeedSequence(seed, split, k)). Each draw also carries the flight seed that
fixes its noise, gusts and dropouts. A draw's scenario is the base with its
changes, checked against the scenario schema like any scenario file.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bridge.config import ConfigError, Num, Text, check, load_toml
from sitl.scenario import Scenario, load_scenario
from sitl.vehicle_profile import VehicleProfile, resolve

ENSEMBLES_DIR = Path(__file__).parent / "ensembles"
SPLITS = ("train", "test")
MODES = ("value", "scale", "com_offset")
DISTRIBUTIONS = ("uniform", "log_uniform")

_HEAD = {"description": Text(), "scenario": Text(), "seed": Num(0, 2 ** 32 - 1, integer=True)}
_RANGE = {"description": Text(), "keys": Text(), "mode": Text(MODES), "distribution": Text(DISTRIBUTIONS),
          "low": Num(-1e6, 1e6), "high": Num(-1e6, 1e6)}


@dataclass(frozen=True)
class Range:
    name: str
    description: str
    keys: tuple[str, ...]
    mode: str
    distribution: str
    low: float
    high: float

    def sample(self, rng: np.random.Generator) -> float:
        if self.distribution == "log_uniform":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))


@dataclass(frozen=True)
class Draw:
    split: str
    index: int
    seed: int                    # the flight's seed: its noise, gusts, dropouts
    values: dict[str, float]     # each range's drawn number, by range name
    scenario: Scenario


@dataclass(frozen=True)
class Ensemble:
    path: str
    description: str
    base: Scenario
    seed: int
    ranges: tuple[Range, ...]

    @property
    def name(self) -> str:
        return Path(self.path).stem

    def draw(self, profile: VehicleProfile, split: str, index: int) -> Draw:
        """Draw `index` of `split`: the same numbers on every call, for every profile (only the CoM offset's
        torque depends on the profile's mass)."""
        if split not in SPLITS:
            raise ValueError(f"split {split!r}: not one of {SPLITS}")
        if index < 0:
            raise ValueError(f"draw index {index} < 0")
        seq = np.random.SeedSequence([self.seed, SPLITS.index(split), index])
        rng = np.random.default_rng(seq)
        values = {r.name: r.sample(rng) for r in self.ranges}
        azimuths = {r.name: float(rng.uniform(-math.pi, math.pi)) for r in self.ranges if r.mode == "com_offset"}
        flight_seed = int(seq.generate_state(1)[0])
        changes: dict[str, object] = {}
        for r in self.ranges:
            if r.mode != "com_offset":
                changes |= _changes(self.base, r, values[r.name])
        scenario = self.base.with_changes(changes) if changes else self.base
        com = [r for r in self.ranges if r.mode == "com_offset"]
        if com:   # after the rest: the torque needs the draw's mass
            weight = scenario.plant(profile).mass_kg * profile.values["body"]["gravity_m_s2"]
            torque = list(scenario.values["bias"]["torque_nm"])
            torque[0] = torque[1] = 0.0
            for r in com:
                rx = values[r.name] * math.cos(azimuths[r.name])
                ry = values[r.name] * math.sin(azimuths[r.name])
                torque[0] += ry * weight
                torque[1] += -rx * weight
            scenario = scenario.with_changes({"bias.torque_nm": torque})
        scenario = Scenario(scenario.path, scenario.values, f"{self.name} {split} {index}")
        return Draw(split, index, flight_seed, values, scenario)

    def draws(self, profile: VehicleProfile, split: str, n: int) -> list[Draw]:
        return [self.draw(profile, split, k) for k in range(n)]

    def corners(self, keys: tuple[str, ...], worse_high: tuple[str, ...]) -> list[Scenario]:
        """The base scenario at every combination of the ends of the ranges that set any of `keys` (a key,
        or a section's prefix such as "plant."); a range setting only keys of `worse_high` (one that only
        gets worse as it grows) at its high end alone. For a check that must hold on every plant the
        ensemble can draw (tools.study.tune_rule's margins); the base alone when no range matches."""
        hit = lambda k, ks: any(k == p or (p.endswith(".") and k.startswith(p)) for p in ks)   # noqa: E731
        ends = [[(r, r.high)] if all(hit(k, worse_high) for k in r.keys) else [(r, r.low), (r, r.high)]
                for r in self.ranges if r.mode != "com_offset" and any(hit(k, keys) for k in r.keys)]
        out = []
        for combo in itertools.product(*ends):
            changes: dict[str, object] = {}
            for r, value in combo:
                changes |= _changes(self.base, r, value)
            out.append(self.base.with_changes(changes) if changes else self.base)
        return out


def load_ensemble(name_or_path: str | Path) -> Ensemble:
    path = resolve(name_or_path, ENSEMBLES_DIR)
    raw = load_toml(path)
    where = str(path)
    ranges_raw = raw.get("ranges")
    if not isinstance(ranges_raw, dict) or not ranges_raw:
        raise ConfigError(f"{where}: ranges: at least one range is needed")
    head = check({k: v for k, v in raw.items() if k != "ranges"}, _HEAD, where)
    base = load_scenario(head["scenario"])
    ranges = []
    for name, table in ranges_raw.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: ranges.{name} must be a table")
        keys = table.get("keys")
        if not isinstance(keys, list) or not keys or not all(isinstance(k, str) for k in keys):
            raise ConfigError(f"{where}: ranges.{name}.keys must be a non-empty list of scenario keys")
        v = check({**table, "keys": ",".join(keys)}, _RANGE, where, f"ranges.{name}.")
        for key in keys:
            sec, _, field = key.partition(".")
            if not isinstance(base.values.get(sec), dict) or field not in base.values[sec]:
                raise ConfigError(f"{where}: ranges.{name}.keys: {key} is no key of scenario {base.name}")
        if not v["low"] < v["high"]:
            raise ConfigError(f"{where}: ranges.{name}: low {v['low']} must be below high {v['high']}")
        if v["distribution"] == "log_uniform" and v["low"] <= 0:
            raise ConfigError(f"{where}: ranges.{name}: a log_uniform range needs low > 0")
        if v["mode"] == "com_offset" and (keys != ["bias.torque_nm"] or v["low"] < 0):
            raise ConfigError(f"{where}: ranges.{name}: com_offset applies to [\"bias.torque_nm\"], offsets >= 0")
        ranges.append(Range(name, v["description"], tuple(keys), v["mode"], v["distribution"], v["low"], v["high"]))
    # every draw must be a valid scenario: the ends of each range are checked now, not at the first bad draw
    for r in ranges:
        if r.mode != "com_offset":
            for end in (r.low, r.high):
                _checked_end(base, r, end, where)
    return Ensemble(where, head["description"], base, int(head["seed"]), tuple(ranges))


def _changes(base: Scenario, r: Range, value: float) -> dict[str, object]:
    """The scenario changes a "value" or "scale" range makes for its drawn number."""
    changes: dict[str, object] = {}
    for key in r.keys:
        sec, _, field = key.partition(".")
        v = base.values[sec][field]
        if r.mode == "value":
            changes[key] = value
        else:
            changes[key] = [x * value for x in v] if isinstance(v, tuple) else v * value
    return changes


def _checked_end(base: Scenario, r: Range, value: float, where: str) -> None:
    for key in r.keys:
        sec, _, field = key.partition(".")
        if r.mode == "value" and isinstance(base.values[sec][field], tuple):
            raise ConfigError(f"{where}: ranges.{r.name}: {key} is a vector: use mode \"scale\"")
    try:
        base.with_changes(_changes(base, r, value))
    except ConfigError as e:
        raise ConfigError(f"{where}: ranges.{r.name} = {value}: {e}") from None

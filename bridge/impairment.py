"""Link and process impairment as data: what a real lab does to timing, in a file both batch and live read.

A file (impairments/*.toml, strict: an unknown key, a wrong type or an
out-of-range value stops with "FILE: key ...") names, per link - `mocap`
(poses on Zenoh), `command` (setpoints on MAVLink), `telemetry` (the
vehicle's messages) - an added latency (a constant plus jitter drawn from a
named distribution), loss (independent, plus bursts by a Gilbert-Elliott
chain), duplication and a rate cap; and per process the loop-period jitter
and a CPU load (workers and duty cycle) to start beside it.

Reordering is not a separate knob: it is what jitter larger than the
sample spacing does, as on a real network. An impairment never alters what
a sample carries (capture time, sequence number): only when, whether and
how often it arrives.

`LinkDrawStream` makes the per-sample decisions: sample i's on one link is a
function of the seed, the link's name and i alone (its block of LINK_BLOCK
samples has its own generator), so the batch emulation, which numbers the
pose link's samples by mocap frame, and the live pose bridge, which numbers
them by the pose's sequence number (= frame number), apply the same decision
to the same frame, whichever frames the bridge happened to see.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bridge.config import Num, Text, load

IMPAIRMENTS_DIR = Path(__file__).resolve().parent / "impairments"
DISTRIBUTIONS = ("normal", "uniform", "exponential")

_LINK = {
    "latency_s": Num(0.0, 10.0),
    "jitter_s": Num(0.0, 10.0),
    "jitter_distribution": Text(DISTRIBUTIONS),
    "loss": Num(0.0, 1.0),
    "burst_enter": Num(0.0, 1.0),    # Gilbert-Elliott: P(good -> bad) per sample
    "burst_exit": Num(0.0, 1.0),     # P(bad -> good) per sample
    "burst_loss": Num(0.0, 1.0),     # loss probability while bad
    "duplicate": Num(0.0, 1.0),
    "rate_cap_hz": Num(0.0, 1e5),    # 0: no cap
}
SCHEMA = {
    "description": Text(),
    "mocap": _LINK,
    "command": _LINK,
    "telemetry": _LINK,
    "process": {
        "loop_jitter_s": Num(0.0, 1.0),
        "cpu_load_workers": Num(0, 64, integer=True),
        "cpu_load_duty": Num(0.0, 1.0),
    },
}


LINK_BLOCK = 4096   # samples per generator: batch and live draw whole blocks
LINK_STREAMS = {"mocap": 1, "command": 2, "telemetry": 3}   # a link's stream, beside the flight seed


class LinkDraws(NamedTuple):
    added_latency_s: np.ndarray  # (n,) >= 0
    lost: np.ndarray             # (n,) bool
    duplicated: np.ndarray       # (n,) bool


@dataclass(frozen=True)
class LinkImpairment:
    latency_s: float = 0.0
    jitter_s: float = 0.0
    jitter_distribution: str = "normal"
    loss: float = 0.0
    burst_enter: float = 0.0
    burst_exit: float = 1.0
    burst_loss: float = 1.0
    duplicate: float = 0.0
    rate_cap_hz: float = 0.0

    @property
    def is_clean(self) -> bool:
        return (self.latency_s == 0 and self.jitter_s == 0 and self.loss == 0 and self.burst_enter == 0
                and self.duplicate == 0 and self.rate_cap_hz == 0)

    def jitter(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Zero-mean jitter with standard deviation jitter_s (exponential: shifted to zero mean)."""
        if self.jitter_s == 0:
            return np.zeros(n)
        if self.jitter_distribution == "normal":
            return self.jitter_s * rng.standard_normal(n)
        if self.jitter_distribution == "uniform":
            return self.jitter_s * np.sqrt(3.0) * rng.uniform(-1.0, 1.0, n)
        return self.jitter_s * (rng.standard_exponential(n) - 1.0)

    def draw(self, rng: np.random.Generator, n: int) -> LinkDraws:
        """Per-sample decisions for n successive samples; added latency is clipped at zero."""
        latency = np.maximum(self.latency_s + self.jitter(rng, n), 0.0)
        lost = rng.random(n) < self.loss
        if self.burst_enter > 0:
            u_state, u_loss = rng.random(n), rng.random(n)
            bad = False
            for i in range(n):   # the chain is sequential by nature
                bad = (u_state[i] >= self.burst_exit) if bad else (u_state[i] < self.burst_enter)
                if bad and u_loss[i] < self.burst_loss:
                    lost[i] = True
        duplicated = rng.random(n) < self.duplicate
        return LinkDraws(latency, lost, duplicated)

    def mean_loss(self) -> float:
        """Expected loss fraction: independent loss combined with the chain's stationary bad share."""
        if self.burst_enter == 0:
            return self.loss
        bad = self.burst_enter / (self.burst_enter + self.burst_exit)
        return 1.0 - (1.0 - self.loss) * (1.0 - bad * self.burst_loss)


class LinkDrawStream:
    """The decisions of one link under one seed, addressed by sample number.

    Block b (samples b * LINK_BLOCK ...) is drawn by LinkImpairment.draw from
    its own generator, SeedSequence([seed, LINK_STREAMS[link], b]): any sample
    is reached without drawing the ones before it (a bridge that starts late,
    or a hostile sequence number, costs one block). The burst chain starts
    good at each block's first sample (its memory is a few samples, a block is
    minutes)."""

    def __init__(self, link: LinkImpairment, seed: int, name: str):
        if name not in LINK_STREAMS:
            raise ValueError(f"no link {name!r} (one of {', '.join(LINK_STREAMS)})")
        if not 0 <= seed < 2**63:
            raise ValueError(f"seed {seed} is outside 0 .. 2^63 - 1")
        self.link, self.seed, self.stream = link, int(seed), LINK_STREAMS[name]
        self._block, self._draws = -1, None

    def block(self, b: int) -> LinkDraws:
        if b != self._block:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.stream, int(b)]))
            self._block, self._draws = b, self.link.draw(rng, LINK_BLOCK)
        return self._draws

    def at(self, i: int) -> tuple[float, bool, bool]:
        """Sample i's (added latency, lost, duplicated); i >= 0."""
        if i < 0:
            raise ValueError(f"sample number {i} is negative")
        d, k = self.block(i // LINK_BLOCK), i % LINK_BLOCK
        return float(d.added_latency_s[k]), bool(d.lost[k]), bool(d.duplicated[k])

    def first(self, n: int) -> LinkDraws:
        """Samples 0 .. n-1, as the batch emulation takes them."""
        blocks = [LinkDraws(*(np.copy(a) for a in self.block(b))) for b in range(max(1, -(-n // LINK_BLOCK)))]
        return LinkDraws(*(np.concatenate(parts)[:n] for parts in zip(*blocks, strict=True)))


def rate_capped(send_times_s: np.ndarray, cap_hz: float) -> np.ndarray:
    """Which samples a rate cap lets through (a sample closer than 1/cap to the last one passed is dropped)."""
    keep = np.ones(len(send_times_s), dtype=bool)
    if cap_hz <= 0:
        return keep
    gap = 1.0 / cap_hz
    last = -np.inf
    for i, t in enumerate(send_times_s):
        if t - last + 1e-12 < gap:
            keep[i] = False
        else:
            last = t
    return keep


@dataclass(frozen=True)
class Impairment:
    path: str
    description: str
    mocap: LinkImpairment
    command: LinkImpairment
    telemetry: LinkImpairment
    loop_jitter_s: float
    cpu_load_workers: int
    cpu_load_duty: float

    @property
    def name(self) -> str:
        return Path(self.path).stem

    @property
    def pose_only(self) -> bool:
        """Nothing but the pose link and the loops' timing: what the lockstep pair can fly (tools.flights.lockstep);
        impaired MAVLink links and busy workers need the real-time programs."""
        return self.command.is_clean and self.telemetry.is_clean and self.cpu_load_workers == 0

    def with_mocap(self, **changes) -> "Impairment":
        """A copy with some mocap-link fields changed (the sweep's grid points)."""
        return replace(self, mocap=replace(self.mocap, **changes))


def load_impairment(name_or_path: str | Path) -> Impairment:
    text = str(name_or_path)
    path = IMPAIRMENTS_DIR / f"{text}.toml" if "/" not in text and not text.endswith(".toml") else Path(text)
    v = load(path, SCHEMA)
    p = v["process"]
    return Impairment(str(path), v["description"], *(LinkImpairment(**v[k]) for k in ("mocap", "command", "telemetry")),
                      p["loop_jitter_s"], int(p["cpu_load_workers"]), p["cpu_load_duty"])


CLEAN = Impairment("clean", "no impairment", LinkImpairment(), LinkImpairment(), LinkImpairment(), 0.0, 0, 0.0)

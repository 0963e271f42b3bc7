"""Paired comparisons of two schemes flown on the same draws, and the multiplicity correction over a family.

Every scheme flies the same ensemble draws with the same seeds, so a comparison
is made draw by draw, not between two unpaired intervals:

- the effect is the geometric mean of the per-draw ratios a_i / b_i of the two
  RMS errors, with a Student-t 95 % interval on their logarithms (draws where
  both flew to the end);
- the test is Wilcoxon's signed-rank test on the log ratios, a failed run (no
  score: diverged, landed by a failsafe, never took off) ranked as the worst
  outcome of its draw (it loses to any score; two failures tie): it needs no
  normality of the ratios and keeps the draws a scheme failed on;
- the family of comparisons a table reads gets Holm's step-down correction
  (`holm`): "clear" means an adjusted p below ALPHA;
- a percentile (the p90 of pos~ over the draws) gets a paired bootstrap
  interval of the difference (`p90_difference`, scipy.stats.bootstrap).

Pure: arrays in, numbers out; the bootstrap's generator is seeded by the caller
so that the report regenerates byte for byte.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

ALPHA = 0.05
FAILED_SCORE_M = 1e3     # a failed run in a percentile: worse than any flown


@dataclass(frozen=True)
class Paired:
    ratio: float          # geometric mean of a_i / b_i over the draws both flew (nan if none)
    lo: float             # its 95 % interval
    hi: float
    p: float              # Wilcoxon signed-rank, two-sided, failures ranked worst
    direction: int        # -1: a smaller (better), +1: a larger, 0: no difference at all
    a_wins: int           # draws where a is better (a failure loses to any score)
    b_wins: int
    a_failed: int
    b_failed: int
    p_adjusted: float = math.nan   # Holm over the family (`holm`); nan until adjusted

    @property
    def clear(self) -> bool:
        """A difference the family's correction still calls one."""
        return self.p_adjusted < ALPHA

    def verdict(self) -> int:
        """-1 a clearly better, +1 a clearly worse, 0 not clear."""
        return self.direction if self.clear else 0

    def text(self, a: str, b: str) -> str:
        ratio = (f"{a}/{b} {self.ratio:.2f} [{self.lo:.2f}, {self.hi:.2f}]" if math.isfinite(self.ratio)
                 else f"{a}/{b} no draw both flew")
        fails = "".join(f", {who} failed {k}" for who, k in ((a, self.a_failed), (b, self.b_failed)) if k)
        return f"{ratio}, {self.a_wins}:{self.b_wins} draws{fails}, p_Holm {self.p_adjusted:.2g}"


def compare(a, b) -> Paired:
    """a against b, draw by draw (the same index is the same draw); a non-finite value is a failed run."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise ValueError(f"paired samples must be two equal, non-empty 1-d arrays, got {a.shape} and {b.shape}")
    fa, fb = ~np.isfinite(a), ~np.isfinite(b)
    both = ~fa & ~fb & (a > 0) & (b > 0)
    logs = np.log(a[both] / b[both])
    if len(logs) >= 2:
        mean, sem = float(logs.mean()), float(logs.std(ddof=1) / math.sqrt(len(logs)))
        half = float(stats.t.ppf(0.975, len(logs) - 1)) * sem
        ratio, lo, hi = math.exp(mean), math.exp(mean - half), math.exp(mean + half)
    elif len(logs) == 1:
        ratio = lo = hi = math.exp(float(logs[0]))
    else:
        ratio = lo = hi = math.nan
    # signed "log ratio" per draw, a failure beyond any score's
    worst = float(np.max(np.abs(logs))) + 1.0 if len(logs) else 1.0
    d = np.zeros(len(a))
    d[both] = logs
    d[fa & ~fb] = worst
    d[fb & ~fa] = -worst
    a_wins, b_wins = int(np.sum(d < 0)), int(np.sum(d > 0))
    nonzero = d[d != 0]
    if len(nonzero) == 0:
        p, direction = 1.0, 0
    else:
        p = float(stats.wilcoxon(nonzero, zero_method="wilcox", alternative="two-sided").pvalue)
        ranks = stats.rankdata(np.abs(nonzero))
        signed = float(np.sum(np.sign(nonzero) * ranks))
        direction = int(np.sign(signed))
    return Paired(ratio, lo, hi, p, direction, a_wins, b_wins, int(fa.sum()), int(fb.sum()))


def holm(p_values) -> list[float]:
    """Holm's step-down adjusted p-values (in the given order): the family-wise error stays under the level."""
    p = np.asarray(p_values, dtype=float)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()


def adjusted(comparisons: dict) -> dict:
    """The same comparisons (any keys -> Paired) with their Holm-adjusted p-values over the whole family."""
    keys = list(comparisons)
    ps = holm([comparisons[k].p for k in keys])
    return {k: replace(comparisons[k], p_adjusted=q) for k, q in zip(keys, ps, strict=True)}


def p90_difference(a, b, confidence: float, seed: int, resamples: int = 4000) -> tuple[float, float, float]:
    """p90(a) - p90(b) over the draws and its paired bootstrap interval (percentile method); a failed run
    counts as FAILED_SCORE_M."""
    a = np.where(np.isfinite(a), a, FAILED_SCORE_M)
    b = np.where(np.isfinite(b), b, FAILED_SCORE_M)

    def diff(x, y, axis=-1):
        return np.percentile(x, 90, axis=axis) - np.percentile(y, 90, axis=axis)

    res = stats.bootstrap((a, b), diff, paired=True, vectorized=True, n_resamples=resamples,
                          confidence_level=confidence, method="percentile", random_state=np.random.default_rng(seed))
    return float(diff(a, b)), float(res.confidence_interval.low), float(res.confidence_interval.high)

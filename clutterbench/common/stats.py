"""Uncertainty of the evaluation's figures: bootstrap confidence intervals over episodes, paired
differences between methods on the same episodes, and McNemar's exact test for success.

Every resample is drawn from a generator seeded by the caller, so a report prints the same bytes
for the same records.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

RESAMPLES = 2000
LEVEL = 0.95


@dataclasses.dataclass(frozen=True)
class Interval:
    """A mean with its percentile-bootstrap CI over ``n`` values (NaN when n == 0)."""

    mean: float
    low: float
    high: float
    n: int

    def fmt(self, digits: int = 2) -> str:
        if not self.n:
            return "–"
        return f"{self.mean:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"

    def to_json(self) -> dict:
        return {"mean": _f(self.mean), "low": _f(self.low), "high": _f(self.high), "n": self.n}

    def bounds(self) -> list[float] | None:
        """``[low, high]``, or None when there is no interval (no values, or one group)."""
        return [self.low, self.high] if np.isfinite(self.low) else None


@dataclasses.dataclass(frozen=True)
class Paired:
    """Mean of a - b over the episodes both have, its bootstrap CI, and (for 0/1 outcomes)
    McNemar's exact two-sided p-value. ``significant``: the CI excludes zero, and for 0/1 outcomes
    McNemar's p < 0.05 too (with few discordant episodes the percentile bootstrap is too narrow: at
    0 won / 3 lost of 10 it excludes zero while p = 0.25)."""

    diff: Interval
    p_value: float | None
    wins: int  # episodes where a is 1 and b is 0 (success only)
    losses: int

    @property
    def significant(self) -> bool:
        ci = bool(self.diff.n) and (self.diff.low > 0 or self.diff.high < 0)
        return ci and (self.p_value is None or self.p_value < 0.05)

    def fmt(self, digits: int = 2) -> str:
        if not self.diff.n:
            return "–"
        s = f"{self.diff.mean:+.{digits}f} [{self.diff.low:+.{digits}f}, {self.diff.high:+.{digits}f}]"
        if self.p_value is not None:
            s += " p<0.001" if self.p_value < 0.001 else f" p={self.p_value:.3f}"
        return s + (" *" if self.significant else "")

    def to_json(self) -> dict:
        return {**self.diff.to_json(), "p_value": _f(self.p_value) if self.p_value is not None else None,
                "wins": self.wins, "losses": self.losses, "significant": self.significant}


def wilson(p: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a proportion ``p`` over ``n`` samples."""
    if n == 0:
        return 0.0, 1.0
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _f(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def bootstrap_mean(values, seed: int = 0, resamples: int = RESAMPLES, level: float = LEVEL) -> Interval:
    """Percentile bootstrap CI of the mean of ``values`` (None entries are left out)."""
    v = np.asarray([x for x in values if x is not None], float)
    if not len(v):
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    rng = np.random.default_rng([seed, len(v), 17])
    means = v[rng.integers(0, len(v), size=(resamples, len(v)))].mean(1)
    a = (1 - level) / 2
    lo, hi = np.quantile(means, [a, 1 - a])
    return Interval(float(v.mean()), float(lo), float(hi), len(v))


def cluster_bootstrap(values, groups, seed: int = 0, resamples: int = RESAMPLES, level: float = LEVEL) -> Interval:
    """Percentile bootstrap CI of the mean of ``values`` when they come in correlated ``groups``
    (e.g. the pairs of one clutter): whole groups are resampled, and each resample's mean is its
    total over its count. ``n`` is the number of groups; with fewer than two the bounds are NaN."""
    v = np.asarray(values, float)
    if not len(v):
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    _, g = np.unique(np.asarray(groups).astype(str), return_inverse=True)
    sums, counts = np.bincount(g, weights=v), np.bincount(g).astype(float)
    if len(sums) < 2:  # one clutter says nothing about the spread between clutters
        return Interval(float(v.mean()), float("nan"), float("nan"), len(sums))
    rng = np.random.default_rng([seed, len(sums), 23])
    pick = rng.integers(0, len(sums), size=(resamples, len(sums)))
    means = sums[pick].sum(1) / counts[pick].sum(1)
    a = (1 - level) / 2
    lo, hi = np.quantile(means, [a, 1 - a])
    return Interval(float(v.mean()), float(lo), float(hi), len(sums))


def mcnemar_exact(wins: int, losses: int) -> float:
    """Two-sided exact McNemar p-value: the discordant pairs under Binomial(wins + losses, 1/2)."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return float(min(1.0, 2 * tail))


def paired(a: dict, b: dict, seed: int = 0, binary: bool = False, resamples: int = RESAMPLES) -> Paired:
    """Paired difference a - b over the keys (episodes) both dicts have a value for."""
    keys = sorted(k for k in a if k in b and a[k] is not None and b[k] is not None)
    d = [float(a[k]) - float(b[k]) for k in keys]
    diff = bootstrap_mean(d, seed, resamples)
    if not binary:
        return Paired(diff, None, 0, 0)
    wins = sum(1 for k in keys if a[k] and not b[k])
    losses = sum(1 for k in keys if b[k] and not a[k])
    return Paired(diff, mcnemar_exact(wins, losses), wins, losses)

"""Statistics beyond mean ± std: bootstrap confidence intervals and IQM aggregates.

Implemented with numpy's random Generator (percentile bootstrap) and ``scipy.stats.trim_mean``
for the interquartile mean; rliable is not used (it pins older numpy/scipy versions).

- :func:`bootstrap_ci`: 95% interval of a cell's mean reward, resampling episodes, and seeds
  first when a cell has several (a two-level bootstrap: seeds, then episodes within a seed).
- :func:`iqm_ci`: the IQM of per-scenario means across scenarios (the leaderboard's headline
  number) with a stratified bootstrap: each scenario's episodes are resampled within it.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import trim_mean

N_BOOT = 2000


def _resampled_means(groups: list[np.ndarray], rng: np.random.Generator, n_boot: int) -> np.ndarray:
    """Bootstrap distribution of the pooled mean of ``groups`` (one array per seed)."""
    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    out = np.empty(n_boot)
    for b in range(n_boot):
        picks = rng.integers(len(groups), size=len(groups)) if len(groups) > 1 else [0]
        sample = [groups[i][rng.integers(len(groups[i]), size=len(groups[i]))] for i in picks]
        out[b] = np.concatenate(sample).mean()
    return out


def bootstrap_ci(groups: list[np.ndarray], level: float = 0.95, n_boot: int = N_BOOT,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile interval of the mean (episodes pooled across seeds)."""
    dist = _resampled_means(groups, np.random.default_rng(seed), n_boot)
    alpha = (1 - level) / 2
    return float(np.quantile(dist, alpha)), float(np.quantile(dist, 1 - alpha))


def iqm(values: np.ndarray) -> float:
    return float(trim_mean(np.asarray(values, dtype=float), 0.25))


def iqm_ci(per_scenario: list[list[np.ndarray]], level: float = 0.95, n_boot: int = N_BOOT,
           seed: int = 0) -> tuple[float, float, float]:
    """IQM across scenarios of each scenario's mean, and its stratified-bootstrap interval."""
    rng = np.random.default_rng(seed)
    point = iqm(np.array([np.concatenate([np.asarray(g, float) for g in s]).mean() for s in per_scenario]))
    boots = np.stack([_resampled_means(s, rng, n_boot) for s in per_scenario])  # scenarios × n_boot
    dist = trim_mean(boots, 0.25, axis=0)
    alpha = (1 - level) / 2
    return point, float(np.quantile(dist, alpha)), float(np.quantile(dist, 1 - alpha))

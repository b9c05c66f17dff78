"""Statistics beyond mean ± std: bootstrap intervals of a cell's mean, and rliable's IQM.

- :func:`bootstrap_ci`: 95% percentile interval of a cell's mean reward, resampling seeds and
  then episodes within a seed (a two-level bootstrap; one seed: episodes only).
- :func:`iqm_interval`: rliable's interquartile mean of a (runs × scenarios) score matrix —
  the 25% trimmed mean over all its entries — with rliable's stratified bootstrap interval
  (runs resampled within each scenario), via ``rliable.library.get_interval_estimates``.
  The leaderboard's runs are evaluation episodes (each episode's target-normalised score),
  pooled over training seeds.
"""

from __future__ import annotations

import contextlib
import warnings

import numpy as np

N_BOOT = 2000


def _resampled_means(groups: list[np.ndarray], rng: np.random.Generator, n_boot: int) -> np.ndarray:
    """Bootstrap distribution of the pooled mean of ``groups`` (one array per seed)."""
    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    if len(groups) == 1:  # one draw of every resample: the same stream as the loop below, in one call
        g = groups[0]
        return g[rng.integers(len(g), size=(n_boot, len(g)))].mean(axis=1)
    out = np.empty(n_boot)
    for b in range(n_boot):
        picks = rng.integers(len(groups), size=len(groups))
        sample = [groups[i][rng.integers(len(groups[i]), size=len(groups[i]))] for i in picks]
        out[b] = np.concatenate(sample).mean()
    return out


def bootstrap_ci(
    groups: list[np.ndarray], level: float = 0.95, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, float]:
    """Percentile interval of the mean (episodes pooled across seeds)."""
    dist = _resampled_means(groups, np.random.default_rng(seed), n_boot)
    alpha = (1 - level) / 2
    return float(np.quantile(dist, alpha)), float(np.quantile(dist, 1 - alpha))


def iqm(values: np.ndarray) -> float:
    """The interquartile mean: the mean of the middle 50% of all values (rliable's
    ``aggregate_iqm``, scipy's 25% ``trim_mean`` over all entries, computed as scipy computes it
    for finite values without its per-call argument handling: the bootstrap calls it thousands of
    times)."""
    a = np.asarray(values, dtype=float).ravel()
    cut = int(0.25 * a.size)
    return float(np.mean(np.partition(a, (cut, a.size - cut - 1))[cut : a.size - cut]))


def _improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """rliable's ``probability_of_improvement`` of two (runs × scenarios) matrices: per scenario
    the Mann-Whitney U of X over Y divided by the pairs (ties count half; equal columns 0.5),
    averaged over scenarios.  U is counted over all pairs (exact half-integers, as scipy's rank
    sums are), not through ``scipy.stats.mannwhitneyu``'s per-call machinery."""
    probabilities = []
    for task in range(scores_x.shape[1]):
        x, y = scores_x[:, task], scores_y[:, task]
        if np.array_equal(x, y):
            probabilities.append(0.5)
            continue
        above = np.count_nonzero(x[:, None] > y[None, :]) + 0.5 * np.count_nonzero(x[:, None] == y[None, :])
        probabilities.append(above / (len(x) * len(y)))
    return np.mean(probabilities)


def _spread(runs: np.ndarray, n: int) -> np.ndarray:
    """``n`` of ``runs`` evenly spaced along it (all of them when there are ``n``): a scenario
    whose runs are several seeds' episodes one after another keeps each seed's share."""
    runs = np.asarray(runs)
    return runs if len(runs) == n else runs[np.round(np.linspace(0, len(runs) - 1, n)).astype(int)]


def score_matrix(per_scenario: list[np.ndarray]) -> np.ndarray:
    """(runs × scenarios) from one score array per scenario; rliable needs as many runs in
    every scenario, so each keeps ``min`` runs, evenly spaced (:func:`_spread`): under the
    protocol a cell is 50 episodes, and a scenario with several victim seeds keeps episodes of
    every seed rather than its first seed's."""
    n = min(len(s) for s in per_scenario)
    return np.stack([_spread(np.asarray(s, dtype=float), n) for s in per_scenario], axis=1)


@contextlib.contextmanager
def _global_seed(seed: int):
    """NumPy's global generator seeded for the block, then restored: arch (under rliable) ignores
    the RandomState rliable hands it and draws from the global one, so without this the same
    records gave other intervals on every run (and the committed pages could not be checked)."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm_interval(
    scores: np.ndarray, level: float = 0.95, reps: int = N_BOOT, seed: int = 0
) -> tuple[float, float, float]:
    """rliable's IQM of a (runs × scenarios) matrix and its stratified-bootstrap interval."""
    from rliable import library as rly

    scores = np.asarray(scores, dtype=float)
    if scores.ndim != 2 or scores.size == 0:
        raise ValueError(f"expected a non-empty (runs × scenarios) matrix, got shape {scores.shape}")
    if len(scores) == 1:  # one run: nothing to resample
        point = iqm(scores)
        return point, point, point
    with warnings.catch_warnings(), _global_seed(seed):  # arch deprecates the RandomState it is given
        warnings.simplefilter("ignore", FutureWarning)
        points, intervals = rly.get_interval_estimates(
            {"score": scores},
            lambda x: np.array([iqm(x)]),
            reps=reps,
            confidence_interval_size=level,
            random_state=np.random.RandomState(seed),
        )
    lo, hi = intervals["score"][:, 0]
    return float(points["score"][0]), float(lo), float(hi)


def iqm_ci(
    per_scenario: list[list[np.ndarray]], level: float = 0.95, n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, float, float]:
    """:func:`iqm_interval` over scenarios given as lists of per-seed score arrays."""
    return iqm_interval(
        score_matrix([np.concatenate([np.asarray(g, float) for g in s]) for s in per_scenario]), level, n_boot, seed
    )


def probability_of_improvement(
    x: list[np.ndarray], y: list[np.ndarray], level: float = 0.95, reps: int = N_BOOT, seed: int = 0
) -> tuple[float, float, float]:
    """rliable's probability of improvement P(X > Y) of method X over Y — per scenario the
    Mann-Whitney probability that an episode of X scores above one of Y (ties count half),
    averaged over scenarios, so it is free of each scenario's reward scale — with its
    stratified-bootstrap interval.  ``x`` and ``y``: one array of episode scores per scenario."""
    from rliable import library as rly

    xs, ys = score_matrix(list(x)), score_matrix(list(y))
    n = min(len(xs), len(ys))
    with warnings.catch_warnings(), _global_seed(seed):
        warnings.simplefilter("ignore", FutureWarning)
        points, intervals = rly.get_interval_estimates(
            {"pair": (_spread(xs, n), _spread(ys, n))},
            _improvement,
            reps=reps,
            confidence_interval_size=level,
            random_state=np.random.RandomState(seed),
        )
    lo, hi = intervals["pair"][:, 0] if intervals["pair"].ndim == 2 else intervals["pair"]
    return float(np.ravel(points["pair"])[0]), float(lo), float(hi)


def performance_profile(
    per_scenario: list[np.ndarray], taus: np.ndarray, level: float = 0.95, reps: int = N_BOOT, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """rliable's performance profile: for each threshold τ, the fraction of runs (episodes) over
    all scenarios whose score exceeds τ, with its stratified-bootstrap interval (lower, upper)."""
    from rliable import library as rly

    scores = score_matrix(list(per_scenario))
    if len(scores) == 1:
        point = (scores.ravel()[:, None] > np.asarray(taus)[None, :]).mean(axis=0)
        return point, point, point
    with warnings.catch_warnings(), _global_seed(seed):
        warnings.simplefilter("ignore", FutureWarning)
        profiles, intervals = rly.create_performance_profile(
            {"m": scores}, np.asarray(taus, float), reps=reps, confidence_interval_size=level
        )
    return profiles["m"], intervals["m"][0], intervals["m"][1]

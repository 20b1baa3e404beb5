"""How far apart two groups of trials are on one measure: the Wasserstein-1 distance, with a
bootstrap over trials.

A group is a list of trials, each contributing a 1-D array of samples of the measure (one
value per trial for completion time, many per trial for herder speed). The distance between
two groups is the Wasserstein-1 (earth mover's) distance between their pooled samples, in the
measure's own unit: the area between the two empirical distribution functions, i.e. how far,
on average, the one distribution's mass must move to become the other.

Frames of one trial are not independent, so the bootstrap resamples whole trials: each
replicate draws every group's trials with replacement, pools their samples and takes the
distance. All groups compared with one reference share the reference's draw in a replicate,
so the difference of two groups' distances has a paired bootstrap too.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from herding.errors import InputError

__all__ = ["bootstrap_distances", "pooled", "wasserstein"]


def wasserstein(a: np.ndarray, b: np.ndarray) -> float:
    """W1 distance between the empirical distributions of samples ``a`` and ``b`` (1-D), in
    their unit; NaN if either is empty."""
    a = np.sort(np.asarray(a, dtype=np.float64).ravel())
    b = np.sort(np.asarray(b, dtype=np.float64).ravel())
    if a.size == 0 or b.size == 0:
        return float("nan")
    grid = np.concatenate([a, b])
    grid.sort()
    fa = np.searchsorted(a, grid[:-1], side="right") / a.size
    fb = np.searchsorted(b, grid[:-1], side="right") / b.size
    return float(np.sum(np.abs(fa - fb) * np.diff(grid)))


def pooled(trials: Sequence[np.ndarray], pick: np.ndarray | None = None) -> np.ndarray:
    """The samples of ``trials`` (or of ``trials[i]`` for i in ``pick``) in one 1-D array."""
    chosen = trials if pick is None else [trials[i] for i in pick]
    if not chosen:
        return np.zeros(0)
    return np.concatenate([np.asarray(t, dtype=np.float64).ravel() for t in chosen])


def bootstrap_distances(
    reference: Sequence[np.ndarray],
    groups: Sequence[Sequence[np.ndarray]],
    replicates: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(replicates, G) W1 distance of each group from the reference in each replicate.

    Each replicate draws len(reference) reference trials with replacement, then for each group
    in order len(group) of its trials; NaN where a draw pools no samples (e.g. only failed
    trials for completion time). A group with no trials is NaN throughout.
    """
    if replicates < 1:
        raise InputError(f"replicates must be >= 1, got {replicates}")
    if not reference:
        raise InputError("the reference group has no trials")
    out = np.full((replicates, len(groups)), np.nan)
    for r in range(replicates):
        ref = pooled(reference, rng.integers(0, len(reference), len(reference)))
        for g, trials in enumerate(groups):
            if trials:
                out[r, g] = wasserstein(pooled(trials, rng.integers(0, len(trials), len(trials))),
                                        ref)
    return out

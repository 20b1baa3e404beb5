"""A classifier two-sample test: can a classifier tell two groups of trials apart?

Each trial is one row of features (``herding.measures.features``) with a class label (0 or 1)
and a *group*: the unit whose trials are not independent (a pair of people; the agent's trials
played from one human start). The classifier is L2-regularised logistic regression on
standardised features (missing values filled by the training fold's medians), the classes
weighted to count equally (``Classifier``; scikit-learn, imported when first used).

- **Folds** (``grouped_folds``): every group lies wholly in one fold, so no group's trials are
  on both sides of a split; each class's groups are dealt out separately (largest first, ties
  in random order, each to the fold with fewest trials of that class so far), so every fold
  holds both classes. The number of folds is at most the smaller class's number of groups.
- **Accuracy**: balanced accuracy (the mean of the two classes' hit rates, so chance is 50 %
  whatever the class sizes) of the out-of-fold predictions, each trial predicted once per
  repeat; the reported value is the mean over ``repeats`` random fold assignments. Its 95 %
  interval comes from a bootstrap that resamples groups within each class (a trial's score
  being the fraction of repeats that classified it right).
- **Permutation p**: the labels are permuted between groups (each group keeps one label for
  all its trials; every class keeps its number of groups) and the whole cross-validation is
  run again, ``permutations`` times; p = (1 + #{permuted ≥ observed}) / (1 + permutations).
- **Held-out test** (``held_out_test``): a classifier fitted on one set of trials scores
  another (e.g. one pair left out); its p permutes the held-out labels over the fixed
  predictions (conditional on the fit, the held-out trials are exchangeable under the null).
- **Univariate AUC** (``univariate_auc``): per feature, P(class-1 value > class-0 value) with
  ties counted half; 0.5 = no separation. In-sample and descriptive: which features differ.

Same seed, same numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, cast

import numpy as np

from herding.errors import InputError

__all__ = [
    "CLASSIFIER_C",
    "Classifier",
    "HeldOut",
    "TwoSample",
    "balanced_accuracy",
    "classifier_two_sample_test",
    "fit_classifier",
    "grouped_folds",
    "held_out_test",
    "univariate_auc",
]

CLASSIFIER_C = 1.0
"""Inverse L2 strength of the logistic regression (scikit-learn's C) on standardised features."""
INTERCEPT_SCALING = 10.0
"""liblinear's intercept_scaling: the intercept's penalty is divided by its square (100)."""
INTERVAL = (2.5, 97.5)
"""Percentiles of the bootstrap replicates that bound the reported interval (95 %)."""


@dataclass(frozen=True)
class TwoSample:
    """A cross-validated classifier two-sample test (see the module docstring)."""

    accuracy: float
    """Balanced accuracy, mean over the repeats (0.5 = chance)."""
    ci95: tuple[float, float]
    """Bootstrap interval over groups."""
    repeat_range: tuple[float, float]
    """Lowest and highest accuracy of one repeat."""
    p_permutation: float
    permutations: int
    repeats: int
    folds: int
    n: tuple[int, int]
    """Trials of class 0 and class 1."""
    n_groups: tuple[int, int]
    auc: list[float]
    """Per feature, the univariate AUC (``univariate_auc``)."""
    null_accuracies: list[float]
    """The permuted data's accuracies."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""
        out = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        out["auc"] = [None if not np.isfinite(v) else float(v) for v in self.auc]
        return out


@dataclass(frozen=True)
class HeldOut:
    """A classifier fitted on some trials, scored on others (see ``held_out_test``)."""

    accuracy: float
    """Balanced accuracy on the held-out trials."""
    hit_rates: tuple[float, float]
    """Fraction of the held-out class-0 and class-1 trials classified right."""
    ci95: tuple[float, float]
    """Bootstrap interval, resampling the held-out units within each class."""
    p_permutation: float
    permutations: int
    n: tuple[int, int]
    """Held-out trials of class 0 and class 1."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _check(features: np.ndarray, labels: np.ndarray, groups: Sequence[Any] | np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features (n, d) float, labels (n,) int 0/1, group codes (n,) int); ValueError if bad."""
    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels)
    if x.ndim != 2 or y.shape != (x.shape[0],) or len(groups) != x.shape[0]:
        raise InputError(f"features must be (n, d) with n labels and n groups, got {x.shape}, "
                         f"{y.shape} and {len(groups)}")
    if not np.isin(y, (0, 1)).all():
        raise InputError("labels must be 0 or 1")
    _, codes = np.unique(np.array([str(g) for g in groups]), return_inverse=True)
    return x, y.astype(int), codes


def _group_labels(y: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """(n_groups,) the label of each group; ValueError if a group holds both labels."""
    out = np.full(codes.max() + 1, -1)
    for g in range(out.size):
        values = np.unique(y[codes == g])
        if values.size != 1:
            raise InputError(f"group {g} holds trials of both classes")
        out[g] = values[0]
    return out


def grouped_folds(labels: np.ndarray, groups: Sequence[Any] | np.ndarray, folds: int,
                  rng: np.random.Generator) -> list[np.ndarray]:
    """The test indices of each fold: every group in one fold, both classes in every fold.

    Each class's groups are dealt separately, largest first (ties in an order drawn from
    ``rng``), each to the fold holding fewest trials of that class (the lowest-numbered fold
    on ties, after the folds are shuffled). ValueError if a class has fewer groups than
    ``folds`` or a group holds both classes.
    """
    x = np.zeros((len(labels), 0))
    _, y, codes = _check(x, labels, groups)
    group_label = _group_labels(y, codes)
    sizes = np.bincount(codes)
    assignment = np.full(group_label.size, -1)
    for cls in (0, 1):
        members = np.flatnonzero(group_label == cls)
        if members.size < folds:
            raise InputError(f"class {cls} has {members.size} groups, fewer than {folds} folds")
        members = members[rng.permutation(members.size)]
        members = members[np.argsort(-sizes[members], kind="stable")]
        order = rng.permutation(folds)
        load = np.zeros(folds, dtype=int)
        for g in members:
            fold = order[np.argmin(load[order])]
            assignment[g] = fold
            load[fold] += sizes[g]
    return [np.flatnonzero(assignment[codes] == f) for f in range(folds)]


class Classifier:
    """L2 logistic regression on standardised features, fitted by ``fit_classifier``.

    Missing values are filled with the training trials' median of the feature (0 if it has
    none); every feature is then centred and scaled by the training trials' mean and standard
    deviation (a constant feature is only centred). The regression is scikit-learn's
    ``LogisticRegression`` (liblinear, C = ``CLASSIFIER_C``, intercept_scaling
    ``INTERCEPT_SCALING`` so that the intercept is all but unpenalised), the classes weighted
    to count equally; its random_state is fixed, so fitting one never draws from numpy's
    global generator (which a caller such as CMA-ES may be using).
    """

    def __init__(self, features: np.ndarray, labels: np.ndarray) -> None:
        from sklearn.linear_model import LogisticRegression

        x = np.asarray(features, dtype=np.float64)
        finite = np.isfinite(x)
        counts = finite.sum(0)
        self.fill = np.zeros(x.shape[1])
        for j in np.flatnonzero(counts):
            self.fill[j] = np.median(x[finite[:, j], j])
        filled = np.where(finite, x, self.fill)
        self.mean = filled.mean(0)
        sd = filled.std(0)
        self.scale = np.where(sd > 0, sd, 1.0)
        self.model = LogisticRegression(C=CLASSIFIER_C, solver="liblinear",
                                        intercept_scaling=INTERCEPT_SCALING,
                                        class_weight="balanced", max_iter=1000,
                                        random_state=0)
        self.model.fit(self._standardise(x), np.asarray(labels))

    def _standardise(self, features: np.ndarray) -> np.ndarray:
        x = np.asarray(features, dtype=np.float64)
        return cast(np.ndarray, (np.where(np.isfinite(x), x, self.fill) - self.mean) / self.scale)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(n,) the predicted class (0 or 1) of each row of ``features`` (n, d)."""
        return cast(np.ndarray, self.model.predict(self._standardise(features)).astype(int))


def fit_classifier(features: np.ndarray, labels: np.ndarray) -> Classifier:
    """The ``Classifier`` fitted to ``features`` (n, d; NaN allowed) and ``labels`` (n,)."""
    return Classifier(features, labels)


def balanced_accuracy(labels: np.ndarray, predicted: np.ndarray) -> float:
    """Mean over the two classes of the fraction of that class's trials predicted right."""
    labels = np.asarray(labels)
    right = np.asarray(predicted) == labels
    return float(np.mean([right[labels == c].mean() for c in (0, 1)]))


def _cross_validate(x: np.ndarray, y: np.ndarray, codes: np.ndarray, folds: int, repeats: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(per repeat the balanced accuracy (repeats,), per trial the fraction of repeats that
    classified it right (n,))."""
    accuracies = np.empty(repeats)
    right = np.zeros(y.size)
    for r in range(repeats):
        predicted = np.empty(y.size, dtype=int)
        for test in grouped_folds(y, codes, folds, rng):
            train = np.setdiff1d(np.arange(y.size), test)
            predicted[test] = fit_classifier(x[train], y[train]).predict(x[test])
        accuracies[r] = balanced_accuracy(y, predicted)
        right += predicted == y
    return accuracies, right / repeats


def _bootstrap(score: np.ndarray, y: np.ndarray, units: np.ndarray, replicates: int,
               rng: np.random.Generator) -> tuple[float, float]:
    """95 % interval of the balanced accuracy of per-trial scores (0–1) when the units are
    resampled with replacement within each class."""
    per_class = []
    for c in (0, 1):
        ids = np.unique(units[y == c])
        sums = np.array([score[(units == u) & (y == c)].sum() for u in ids])
        counts = np.array([np.count_nonzero((units == u) & (y == c)) for u in ids])
        draw = rng.integers(0, ids.size, (replicates, ids.size))
        per_class.append(sums[draw].sum(1) / counts[draw].sum(1))
    lo, hi = np.percentile((per_class[0] + per_class[1]) / 2, INTERVAL)
    return float(lo), float(hi)


def univariate_auc(features: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(d,) per feature, P(a class-1 value > a class-0 value) + ½ P(equal), over the trials
    where the feature is finite; NaN where a class has no finite value."""
    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels)
    out = np.full(x.shape[1], np.nan)
    for j in range(x.shape[1]):
        a = x[(y == 1) & np.isfinite(x[:, j]), j]
        b = x[(y == 0) & np.isfinite(x[:, j]), j]
        if a.size and b.size:
            greater = (a[:, None] > b[None, :]).mean()
            equal = (a[:, None] == b[None, :]).mean()
            out[j] = greater + 0.5 * equal
    return out


def classifier_two_sample_test(
    features: np.ndarray,
    labels: np.ndarray,
    groups: Sequence[Any],
    seed: int,
    repeats: int = 10,
    permutations: int = 100,
    folds: int = 5,
    bootstrap: int = 2000,
) -> TwoSample:
    """Cross-validated two-sample test of class 0 against class 1 (module docstring).

    features: (n, d), NaN allowed; labels: (n,) 0 or 1; groups: (n,) hashable, each group
    holding one class. folds: at most this many (fewer if a class has fewer groups; at least
    2). Raises ValueError if a class has fewer than 2 groups.
    """
    x, y, codes = _check(features, labels, groups)
    group_label = _group_labels(y, codes)
    n_groups = (int(np.count_nonzero(group_label == 0)), int(np.count_nonzero(group_label == 1)))
    k = min(folds, *n_groups)
    if k < 2:
        raise InputError(f"each class needs at least 2 groups, got {n_groups}")
    if repeats < 1 or permutations < 0:
        raise InputError(f"repeats must be >= 1 and permutations >= 0, got {repeats}, "
                         f"{permutations}")
    rng = np.random.default_rng(seed)
    accuracies, right = _cross_validate(x, y, codes, k, repeats, rng)
    observed = float(accuracies.mean())
    ci95 = _bootstrap(right, y, codes, bootstrap, rng)
    null = []
    for _ in range(permutations):
        shuffled = group_label[rng.permutation(group_label.size)]
        null.append(float(_cross_validate(x, shuffled[codes], codes, k, repeats, rng)[0].mean()))
    p = (1 + sum(v >= observed - 1e-12 for v in null)) / (1 + permutations)
    return TwoSample(
        accuracy=observed, ci95=ci95,
        repeat_range=(float(accuracies.min()), float(accuracies.max())),
        p_permutation=float(p), permutations=permutations, repeats=repeats, folds=k,
        n=(int(np.count_nonzero(y == 0)), int(np.count_nonzero(y == 1))), n_groups=n_groups,
        auc=[float(v) for v in univariate_auc(x, y)], null_accuracies=null,
    )


def held_out_test(
    train_features: np.ndarray,
    train_labels: np.ndarray,
    test_features: np.ndarray,
    test_labels: np.ndarray,
    test_units: Sequence[Any],
    seed: int,
    permutations: int = 1000,
    bootstrap: int = 2000,
) -> HeldOut:
    """Fit on the training trials, classify the held-out ones (module docstring).

    test_units: (n_test,) the held-out trials' units for the bootstrap interval (e.g. each
    person's trial its own unit, the agent's trials by their start). Both classes must be
    present on both sides.
    """
    x, y, _ = _check(train_features, train_labels, list(range(len(train_labels))))
    xt, yt, units = _check(test_features, test_labels, test_units)
    for name, lab in (("training", y), ("held-out", yt)):
        if np.unique(lab).size != 2:
            raise InputError(f"the {name} trials must hold both classes")
    rng = np.random.default_rng(seed)
    predicted = fit_classifier(x, y).predict(xt)
    observed = balanced_accuracy(yt, predicted)
    null = [balanced_accuracy(yt[rng.permutation(yt.size)], predicted)
            for _ in range(permutations)]
    p = (1 + sum(v >= observed - 1e-12 for v in null)) / (1 + permutations)
    right = (predicted == yt).astype(float)
    return HeldOut(
        accuracy=observed,
        hit_rates=(float(right[yt == 0].mean()), float(right[yt == 1].mean())),
        ci95=_bootstrap(right, yt, units, bootstrap, rng), p_permutation=float(p),
        permutations=permutations,
        n=(int(np.count_nonzero(yt == 0)), int(np.count_nonzero(yt == 1))),
    )

"""What a network's activations add over its inputs (domain-agnostic; Chapter 3's separability
claim with its control).

Three questions, each on plain arrays:

* ``linear_probe``: how much of the activations is a linear function of the inputs — cross-validated
  ridge regression (folds grouped by item, so no game is in both sides), R² overall and per layer
  (variance-weighted over channels, so a channel that never moves weighs nothing).
* ``outcome_gain``: does adding the activations to the inputs predict the outcome better —
  cross-validated logistic regression on the inputs' behaviour vectors alone vs inputs +
  activations (each block standardised and reduced by its own PCA, so the 17,550-d block cannot
  drown the small one by size), same folds for both, with the per-fold differences.
* ``strategy_agreement``: do strategies clustered on the inputs match those on the activations —
  adjusted Rand index.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
from sklearn.compose import ColumnTransformer
from sklearn.decomposition import PCA
from sklearn.linear_model import LogisticRegression, RidgeCV
from sklearn.metrics import adjusted_rand_score, r2_score
from sklearn.model_selection import GroupKFold, StratifiedKFold, cross_val_predict, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

RIDGE_ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


def linear_probe(inputs: np.ndarray, activations: np.ndarray, groups: np.ndarray,
                 layers: Mapping[str, slice], folds: int = 5) -> dict:
    """Cross-validated R² of a ridge map inputs → activations, overall and per layer.

    ``inputs`` (n × d_in) and ``activations`` (n × d_act) are rows of the same decisions; ``groups``
    (n,) the item each row belongs to (folds never split an item); ``layers`` names column slices of
    the activations. Ridge's alpha is chosen inside each training fold (RidgeCV's efficient
    leave-one-out over ``RIDGE_ALPHAS``).
    """
    X = np.asarray(inputs, dtype=np.float64)
    Y = np.asarray(activations, dtype=np.float64)
    groups = np.asarray(groups)
    if len(X) != len(Y) or len(X) != len(groups):
        raise ValueError(f"inputs ({len(X)}), activations ({len(Y)}) and groups ({len(groups)}) differ in rows")
    n_folds = min(folds, len(np.unique(groups)))
    if n_folds < 2:
        raise ValueError("the probe needs at least 2 items to cross-validate")
    model = make_pipeline(StandardScaler(), RidgeCV(alphas=RIDGE_ALPHAS))
    pred = cross_val_predict(model, X, Y, groups=groups, cv=GroupKFold(n_splits=n_folds))
    moving = Y.std(axis=0) > 0

    def r2(sl: slice) -> float | None:
        cols = np.arange(Y.shape[1])[sl]
        cols = cols[moving[cols]]
        return float(r2_score(Y[:, cols], pred[:, cols], multioutput="variance_weighted")) if cols.size else None

    return {"r2": r2(slice(None)), "r2_by_layer": {name: r2(sl) for name, sl in layers.items()},
            "rows": int(len(X)), "items": int(len(np.unique(groups))), "folds": int(n_folds),
            "silent_channels": int((~moving).sum())}


def _block_pipeline(n_in: int, n_act: int, components: int, seed: int, n_fit: int):
    def reducer(d: int):   # PCA cannot keep more components than a training fold has rows
        return make_pipeline(StandardScaler(), PCA(n_components=min(components, d, n_fit), random_state=seed))

    blocks = [("inputs", reducer(n_in), slice(0, n_in))]
    if n_act:
        blocks.append(("activations", reducer(n_act), slice(n_in, n_in + n_act)))
    return make_pipeline(ColumnTransformer(blocks), LogisticRegression(max_iter=2000))


def outcome_gain(inputs: np.ndarray, activations: np.ndarray, outcome, folds: int = 5, components: int = 20,
                 seed: int = 0) -> dict:
    """Cross-validated outcome accuracy from the inputs alone vs inputs + activations (one row per
    item in both). Same stratified folds for both models; ``gain`` is the mean per-fold difference
    and ``gain_folds_positive`` how many folds it is > 0 in."""
    Xi = np.asarray(inputs, dtype=np.float64)
    Xa = np.asarray(activations, dtype=np.float64)
    y = np.asarray(outcome)
    _, counts = np.unique(y, return_counts=True)
    out: dict = {"majority_share": float(counts.max() / len(y)), "accuracy_inputs": None,
                 "accuracy_inputs_and_activations": None, "gain": None}
    n_folds = int(min(folds, counts.min())) if len(counts) > 1 else 0
    if n_folds < 2:
        return out
    cv = StratifiedKFold(n_splits=n_folds, shuffle=True, random_state=seed)
    n_fit = len(y) - -(-len(y) // n_folds)          # the smallest training fold
    alone = cross_val_score(_block_pipeline(Xi.shape[1], 0, components, seed, n_fit), Xi, y, cv=cv)
    both = cross_val_score(_block_pipeline(Xi.shape[1], Xa.shape[1], components, seed, n_fit), np.c_[Xi, Xa], y,
                           cv=cv)
    diff = both - alone
    out.update(accuracy_inputs=float(alone.mean()), accuracy_inputs_and_activations=float(both.mean()),
               gain=float(diff.mean()), gain_fold_std=float(diff.std(ddof=1)),
               gain_folds_positive=int((diff > 0).sum()), folds=n_folds, components_per_block=components)
    return out


def strategy_agreement(labels_a, labels_b) -> float:
    """Adjusted Rand index of two clusterings of the same items (1: identical, ≈0: chance)."""
    return float(adjusted_rand_score(np.asarray(labels_a), np.asarray(labels_b)))

"""Conditions (Chapter 4 §7): per-frame SHAP values of a predictor, the driving conditions of one
prediction (named, with the topic's "high"/"low" expression from the Element Interpreter's ±nσ rule,
:class:`stages.encode.interpreter.TopicExpression`), and the Gini (mean decrease in impurity) comparison.

SHAP explains the model's margin, before calibration: the tree model's log-odds (TreeExplainer,
exact for trees), the MLP's logit (DeepExplainer, DeepLIFT over a background sample: additive like
SHAP, deterministic, and 4× faster per row than GradientExplainer's sampling here, measured; for a
binary MLP the logit difference, i.e. its log-odds). A positive value pushes the prediction
towards the explained class (for the performance predictor: towards "correct").
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch
from scipy.stats import spearmanr
from sklearn.ensemble import RandomForestClassifier

from stages.predict.models import Predictor


class _LogOdds(torch.nn.Module):
    """A binary classifier's logit difference (its log-odds of class 1), one output column."""

    def __init__(self, module: torch.nn.Module):
        super().__init__()
        self.module = module

    def forward(self, x):
        z = self.module(x)
        return z[:, 1:2] - z[:, 0:1]


class Explainer:
    """SHAP values of ``predictor``'s margin, for the class asked per row."""

    def __init__(self, predictor: Predictor, background: np.ndarray | None = None):
        import shap

        self.predictor = predictor
        self.n_classes = len(predictor.classes)
        if predictor.kind == "hgb":
            self._explainer = shap.TreeExplainer(predictor.model)
        elif predictor.kind == "mlp":
            if background is None:
                raise ValueError("the MLP's explainer needs a background sample")
            module = predictor.model.module_
            self._module = _LogOdds(module) if self.n_classes == 2 else module
            bg = torch.as_tensor(np.asarray(background, np.float32))
            self._explainer = shap.DeepExplainer(self._module, bg)
        else:
            raise ValueError(f"no explainer for predictor kind {predictor.kind!r}")

    def values(self, X: np.ndarray, explained: np.ndarray | int | None = None) -> np.ndarray:
        """(n, features) SHAP values: of class 1 for a binary predictor, else of class index
        ``explained`` (an int for every row, or one per row; None: each row's predicted class)."""
        X = self.predictor.check(X)
        if self.predictor.kind == "hgb":
            v = np.asarray(self._explainer.shap_values(X))
        else:
            with warnings.catch_warnings():
                # DeepLIFT passes gradients through modules it has no rule for; ours (Standardize, the
                # log-odds difference) are affine, where the gradient is DeepLIFT's multiplier: exact
                warnings.filterwarnings("ignore", message="unrecognized nn.Module", category=UserWarning)
                v = np.asarray(self._explainer.shap_values(torch.as_tensor(X, dtype=torch.float32),
                                                           check_additivity=False))
        if v.ndim == 3 and v.shape[0] != X.shape[0]:  # (classes, n, f) from older layouts
            v = np.moveaxis(v, 0, -1)
        if self.n_classes == 2:
            return v if v.ndim == 2 else v[..., -1]
        if explained is None:
            explained = np.argmax(self.predictor.proba(X), axis=1)
        idx = np.broadcast_to(np.asarray(explained, dtype=np.int64), (X.shape[0],))
        if (idx < 0).any() or (idx >= self.n_classes).any():
            raise ValueError(f"explained class index out of range 0…{self.n_classes - 1}")
        return v[np.arange(X.shape[0]), :, idx]


EXPRESSION = {1: "high", -1: "low", 0: "typical"}


@dataclass(frozen=True)
class Condition:
    """One driving feature of one prediction."""

    feature: str
    name: str            # the interpreter's name of the topic, or the feature's own name
    expression: str      # high / low / typical
    value: float
    shap: float

    @property
    def effect(self) -> str:
        return "raises" if self.shap > 0 else "lowers"


def conditions(shap_row: np.ndarray, x_row: np.ndarray, expression_row: np.ndarray, features: list[str],
               names: dict[str, str], top: int) -> list[Condition]:
    """The ``top`` features with the largest |SHAP| of one prediction (ties: feature order)."""
    order = np.argsort(-np.abs(shap_row), kind="stable")[:top]
    return [Condition(features[i], names.get(features[i], features[i]), EXPRESSION[int(expression_row[i])],
                      float(x_row[i]), float(shap_row[i])) for i in order if shap_row[i] != 0]


def gini_comparison(X: np.ndarray, y: np.ndarray, shap_values: np.ndarray, features: list[str],
                    trees: int, depth: int, seed: int, top: int = 5) -> dict:
    """The text's check of SHAP against a random forest's Gini importances (mean decrease in impurity):
    Spearman rank correlation of the two importance vectors and the overlap of their top ``top``."""
    forest = RandomForestClassifier(n_estimators=trees, max_depth=depth, random_state=seed, n_jobs=1).fit(X, y)
    gini = forest.feature_importances_
    mean_abs = np.abs(shap_values).mean(axis=0)
    rho = spearmanr(gini, mean_abs).statistic
    top_gini = [features[i] for i in np.argsort(-gini)[:top]]
    top_shap = [features[i] for i in np.argsort(-mean_abs)[:top]]
    return {"spearman": None if not np.isfinite(rho) else round(float(rho), 4),
            "top_overlap": len(set(top_gini) & set(top_shap)), "top": top,
            "top_gini": top_gini, "top_shap": top_shap,
            "gini": {f: round(float(g), 5) for f, g in zip(features, gini)},
            "mean_abs_shap": {f: round(float(m), 5) for f, m in zip(features, mean_abs)}}

"""The competency predictors' models: a torch MLP (the text's Figure 49) and a gradient-boosted tree
model (scikit-learn's HistGradientBoostingClassifier), behind one small interface, with their
calibration maps and a persistence format that refuses files of another schema.

Domain-agnostic: a feature matrix and class labels in, class probabilities out.
Persistence: the tree model in scikit-learn's own format (joblib), the MLP as a torch state dict
(loaded with ``weights_only=True``); beside each, its header (schema, kind, feature names, classes,
calibration) as JSON, checked on load.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import joblib
import numpy as np
import torch
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.isotonic import IsotonicRegression
from sklearn.linear_model import LogisticRegression
from sklearn.utils.validation import check_is_fitted

from stages import artifacts
from stages.params import MLPParams, TreeModelParams

PREDICTOR_SCHEMA = "caml.competency_predictor"
PREDICTOR_VERSION = 1
MIN_GROUP_ROWS = 20        # fewer rows of one familiarity verdict: that verdict gets the pooled map


class Standardize(torch.nn.Module):
    """(x − mean) / std as a layer, so explainers and callers feed raw features."""

    def __init__(self, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


def build_mlp(n_in: int, n_out: int, hidden: Sequence[int], dropout: float,
              mean: np.ndarray | None = None, std: np.ndarray | None = None) -> torch.nn.Sequential:
    """Standardize → [Linear → ReLU → Dropout] per hidden width → Linear (logits)."""
    mean_t = torch.zeros(n_in) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
    std_t = torch.ones(n_in) if std is None else torch.as_tensor(std, dtype=torch.float32)
    layers: list[torch.nn.Module] = [Standardize(mean_t, std_t)]
    width = n_in
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.ReLU(), torch.nn.Dropout(dropout)]
        width = h
    layers.append(torch.nn.Linear(width, n_out))
    return torch.nn.Sequential(*layers)


class TorchMLPClassifier(ClassifierMixin, BaseEstimator):
    """A scikit-learn-style classifier around :func:`build_mlp`, trained with Adam on cross-entropy.

    Deterministic for a seed: the initialisation and dropout draw from a seeded fork of torch's
    generator, the shuffles from a local ``torch.Generator``.
    """

    def __init__(self, hidden: Sequence[int] = (128, 64), epochs: int = 60, lr: float = 1e-3,
                 batch_size: int = 256, weight_decay: float = 1e-4, dropout: float = 0.1, seed: int = 0):
        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.batch_size = batch_size
        self.weight_decay = weight_decay
        self.dropout = dropout
        self.seed = seed

    def fit(self, X, y):
        X = np.asarray(X, dtype=np.float32)
        y = np.asarray(y)
        self.classes_, target = np.unique(y, return_inverse=True)
        self.n_features_in_ = X.shape[1]
        std = X.std(axis=0)
        gen = torch.Generator().manual_seed(self.seed)
        # The initialisation and dropout masks draw from torch's global generator: seed it inside a
        # fork so a fit is reproducible and leaves the caller's random state alone.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.module_ = build_mlp(X.shape[1], len(self.classes_), self.hidden, self.dropout,
                                     X.mean(axis=0), np.where(std > 1e-8, std, 1.0))
            opt = torch.optim.Adam(self.module_.parameters(), lr=self.lr, weight_decay=self.weight_decay)
            xt, yt = torch.from_numpy(X), torch.from_numpy(target.astype(np.int64))
            loss_fn = torch.nn.CrossEntropyLoss()
            self.module_.train()
            for _ in range(self.epochs):
                order = torch.randperm(len(xt), generator=gen)
                for lo in range(0, len(xt), self.batch_size):
                    b = order[lo:lo + self.batch_size]
                    opt.zero_grad()
                    loss_fn(self.module_(xt[b]), yt[b]).backward()
                    opt.step()
        self.module_.eval()
        return self

    def predict_proba(self, X) -> np.ndarray:
        check_is_fitted(self, "module_")
        X = np.asarray(X, dtype=np.float32)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has shape {X.shape}; the MLP was fitted on {self.n_features_in_} features")
        with torch.no_grad():
            return torch.softmax(self.module_(torch.from_numpy(X)), dim=1).numpy().astype(np.float64)

    def predict(self, X) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def state(self) -> dict:
        """Everything needed to rebuild the fitted model: tensors and plain values only."""
        check_is_fitted(self, "module_")
        return {"config": {"hidden": list(self.hidden), "epochs": self.epochs, "lr": self.lr,
                           "batch_size": self.batch_size, "weight_decay": self.weight_decay,
                           "dropout": self.dropout, "seed": self.seed, "n_features_in": int(self.n_features_in_),
                           "n_classes": int(len(self.classes_))},
                "state_dict": self.module_.state_dict()}

    @classmethod
    def from_state(cls, state: dict, classes: np.ndarray) -> "TorchMLPClassifier":
        c = dict(state["config"])
        n_in, n_out = c.pop("n_features_in"), c.pop("n_classes")
        m = cls(**{**c, "hidden": tuple(c["hidden"])})
        m.module_ = build_mlp(n_in, n_out, m.hidden, m.dropout)
        m.module_.load_state_dict(state["state_dict"])
        m.module_.eval()
        m.classes_, m.n_features_in_ = np.asarray(classes), n_in
        return m


def make_model(kind: str, tree: TreeModelParams, mlp: MLPParams, seed: int):
    """The unfitted model of ``kind`` ("hgb" or "mlp") the params describe."""
    if kind == "hgb":
        return HistGradientBoostingClassifier(max_iter=tree.max_iter, learning_rate=tree.learning_rate,
                                              max_depth=tree.max_depth, max_leaf_nodes=tree.max_leaf_nodes,
                                              l2_regularization=tree.l2_regularization,
                                              early_stopping=tree.early_stopping, random_state=seed)
    if kind == "mlp":
        return TorchMLPClassifier(_widths(mlp.hidden), mlp.epochs, mlp.lr, mlp.batch_size, mlp.weight_decay,
                                  mlp.dropout, seed)
    raise ValueError(f"model kind must be 'hgb' or 'mlp', got {kind!r}")


def _widths(hidden: Sequence[int]) -> tuple[int, ...]:
    return tuple(int(h) for h in hidden)


@dataclass
class Calibration:
    """A monotone map from the model's P(class 1) to a calibrated probability, as plain numbers:
    isotonic = piecewise-linear knots (clipped outside), sigmoid (Platt) = a, b of 1/(1+exp(−(a·s+b))).

    By familiarity (``unfamiliar`` set): two maps, this one for the frames the familiarity verdict
    calls familiar and ``unfamiliar`` for the rest. Under shift the same raw score means a lower
    accuracy, and the verdict says which frames are shifted; one pooled map averages the two worlds
    and is miscalibrated in both. Such a map needs each frame's verdict when it is applied.

    By familiarity tiers (``tier_maps`` set, on this map and on ``unfamiliar``): each verdict's frames
    split further into tiers of their familiarity score at ``tier_cuts`` (quantiles of the rows it was
    fitted on; a frame at a cut goes to the tier above), a map each: a frame that only just passes
    the verdict is not mapped as a typical familiar one. A tier with too few rows keeps its verdict's
    map. Such a map needs each frame's familiarity score too.

    By familiarity score, continuously (method ``familiarity_logistic``, ``coef`` set): one logistic
    regression of the outcome on logit(score), the familiarity score and their product. Tiers and
    verdicts are fitted on the familiarity range the calibration rows span; a frame less familiar
    than any of them gets the least familiar tier's map, while the logistic map goes on lowering its
    probability with its familiarity score. Without a familiarity score (``coef`` of two numbers: the
    one-thing ablation) it is Platt scaling on logit(score)."""

    method: str = "none"
    knots_x: list[float] = field(default_factory=list)
    knots_y: list[float] = field(default_factory=list)
    a: float = 1.0
    b: float = 0.0
    unfamiliar: "Calibration | None" = None
    tier_cuts: list[float] | None = None
    tier_maps: "list[Calibration] | None" = None
    coef: list[float] | None = None        # familiarity_logistic: weights of logit(s), f, logit(s)·f, bias

    def __post_init__(self) -> None:
        # read back from a predictor's JSON header
        if isinstance(self.unfamiliar, dict):
            self.unfamiliar = Calibration(**self.unfamiliar)
        if self.tier_maps is not None:
            self.tier_maps = [Calibration(**m) if isinstance(m, dict) else m for m in self.tier_maps]

    @classmethod
    def fit(cls, method: str, score: np.ndarray, outcome: np.ndarray, familiar: np.ndarray | None = None,
            familiarity: np.ndarray | None = None, tiers: int = 1) -> "Calibration":
        """One map on every row; (``familiar`` given) one map per verdict; (``familiarity`` and
        ``tiers`` > 1 too) each verdict's rows in ``tiers`` equal-count tiers of their familiarity
        score, a map each. A verdict with fewer than :data:`MIN_GROUP_ROWS` rows gets the pooled map."""
        score, outcome = np.asarray(score, float), np.asarray(outcome, float)
        if familiar is not None:
            familiar = np.asarray(familiar, bool)
            if familiar.shape != score.shape:
                raise ValueError(f"{familiar.shape[0]} familiarity verdicts for {score.shape[0]} scores")
            if tiers > 1:
                familiarity = np.asarray(familiarity if familiarity is not None else np.nan, float)
                if familiarity.shape != score.shape or not np.isfinite(familiarity).all():
                    raise ValueError(f"calibration by {tiers} familiarity tiers needs a finite familiarity score "
                                     f"per row ({score.shape[0]})")
            pooled = cls.fit(method, score, outcome)
            maps = []
            for m in (familiar, ~familiar):
                side = cls.fit(method, score[m], outcome[m]) if m.sum() >= MIN_GROUP_ROWS else pooled
                if tiers > 1 and m.any():
                    side = side._with_tiers(method, score[m], outcome[m], familiarity[m], tiers)
                maps.append(side)
            return dataclasses.replace(maps[0], unfamiliar=maps[1])
        if method == "isotonic":
            iso = IsotonicRegression(out_of_bounds="clip", y_min=0.0, y_max=1.0).fit(score, outcome)
            return cls("isotonic", iso.X_thresholds_.tolist(), iso.y_thresholds_.tolist())
        if method == "sigmoid":
            lr = LogisticRegression(C=1e6).fit(score[:, None], outcome.astype(int))
            return cls("sigmoid", a=float(lr.coef_[0, 0]), b=float(lr.intercept_[0]))
        raise ValueError(f"calibration must be 'isotonic' or 'sigmoid', got {method!r}")

    @classmethod
    def fit_familiarity_logistic(cls, score: np.ndarray, outcome: np.ndarray,
                                 familiarity: np.ndarray | None) -> "Calibration":
        """The logistic map of logit(score), the familiarity score and their product (``familiarity``
        None: of logit(score) alone)."""
        score, outcome = np.asarray(score, float), np.asarray(outcome, bool)
        if familiarity is not None:
            familiarity = np.asarray(familiarity, float)
            if familiarity.shape != score.shape or not np.isfinite(familiarity).all():
                raise ValueError(f"calibration by familiarity score needs a finite familiarity score per row "
                                 f"({score.shape[0]} scores, {familiarity.shape[0]} familiarity scores)")
        if len(np.unique(outcome)) < 2:
            raise ValueError(f"calibration by familiarity score needs right and wrong rows, got {len(outcome)} "
                             f"rows all {'right' if outcome.all() else 'wrong'}")
        lr = LogisticRegression(C=1e6, max_iter=5000).fit(_logistic_inputs(score, familiarity), outcome.astype(int))
        return cls("familiarity_logistic", coef=[*map(float, lr.coef_[0]), float(lr.intercept_[0])])

    def _with_tiers(self, method: str, score: np.ndarray, outcome: np.ndarray, familiarity: np.ndarray,
                    tiers: int) -> "Calibration":
        """This map with its rows split into ``tiers`` familiarity tiers, a map each (this one where a
        tier has too few rows)."""
        cuts = np.quantile(familiarity, np.arange(1, tiers) / tiers).tolist()
        tier = np.searchsorted(cuts, familiarity, side="right")
        maps = [Calibration.fit(method, score[tier == t], outcome[tier == t]) if (tier == t).sum() >= MIN_GROUP_ROWS
                else dataclasses.replace(self) for t in range(tiers)]
        return dataclasses.replace(self, tier_cuts=[float(c) for c in cuts], tier_maps=maps)

    @property
    def by_familiarity(self) -> bool:
        return self.unfamiliar is not None

    @property
    def by_tiers(self) -> bool:
        return self.tier_maps is not None or (self.unfamiliar is not None and self.unfamiliar.tier_maps is not None)

    def __call__(self, score, familiar=None, familiarity=None) -> np.ndarray:
        score = np.asarray(score, float)
        if self.method == "familiarity_logistic":
            if len(self.coef) == 2:
                x = _logistic_inputs(score.ravel(), None)
            elif familiarity is None:
                raise ValueError("this calibration map is by familiarity score: pass each frame's familiarity score")
            else:
                x = _logistic_inputs(score.ravel(), np.broadcast_to(np.asarray(familiarity, float), score.shape).ravel())
            return _sigmoid(x @ self.coef[:-1] + self.coef[-1]).reshape(score.shape)
        if not self.by_familiarity:
            return self._map(score)
        if familiar is None:
            raise ValueError("this calibration map is by familiarity: pass each frame's familiarity verdict")
        if self.by_tiers and familiarity is None:
            raise ValueError("this calibration map is by familiarity tiers: pass each frame's familiarity score")
        familiar = np.broadcast_to(np.asarray(familiar, bool), score.shape)
        fam = None if familiarity is None else np.broadcast_to(np.asarray(familiarity, float), score.shape)
        return np.where(familiar, self._tiered(score, fam), self.unfamiliar._tiered(score, fam))

    def _tiered(self, score: np.ndarray, familiarity: np.ndarray | None) -> np.ndarray:
        if self.tier_maps is None:
            return self._map(score)
        tier = np.searchsorted(self.tier_cuts, familiarity, side="right")
        return np.choose(tier, [m._map(score) for m in self.tier_maps])

    def _map(self, score: np.ndarray) -> np.ndarray:
        if self.method == "isotonic":
            return np.interp(score, self.knots_x, self.knots_y)
        if self.method == "sigmoid":
            return _sigmoid(self.a * score + self.b)
        return score

    def to_dict(self) -> dict:
        """Plain numbers for a JSON header; a pooled map has no ``unfamiliar`` key, a map by verdict no
        ``tier_cuts`` / ``tier_maps`` keys, any but the logistic one no ``coef`` (the header formats
        written before those existed)."""
        nested = ("unfamiliar", "tier_cuts", "tier_maps", "coef")
        d = {k: v for k, v in vars(self).items() if k not in nested}
        if self.unfamiliar is not None:
            d["unfamiliar"] = self.unfamiliar.to_dict()
        if self.tier_maps is not None:
            d["tier_cuts"], d["tier_maps"] = list(self.tier_cuts), [m.to_dict() for m in self.tier_maps]
        if self.coef is not None:
            d["coef"] = list(self.coef)
        return d


def _logistic_inputs(score: np.ndarray, familiarity: np.ndarray | None) -> np.ndarray:
    """The logistic map's inputs: logit(score) (clipped to 1e-6 from 0 and 1, where the model's
    probability saturates), with the familiarity score f and logit(score)·f."""
    p = np.clip(np.asarray(score, float), 1e-6, 1 - 1e-6)
    ls = np.log(p / (1 - p))
    return ls[:, None] if familiarity is None else np.column_stack([ls, familiarity, ls * familiarity])


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


@dataclass
class Predictor:
    """A fitted model with its feature names, classes and (binary) calibration."""

    kind: str
    model: object
    feature_names: list[str]
    classes: list
    calibration: Calibration = field(default_factory=Calibration)
    info: dict = field(default_factory=dict)   # e.g. the encoder version the features came from

    def check(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != len(self.feature_names):
            raise ValueError(f"feature matrix of shape {X.shape}: this predictor takes {len(self.feature_names)} "
                             f"features ({', '.join(self.feature_names[:3])}, …)")
        return X

    def proba(self, X) -> np.ndarray:
        """Uncalibrated class probabilities (n, classes)."""
        return np.asarray(self.model.predict_proba(self.check(X)), dtype=np.float64)

    def calibrated(self, X, familiar=None, familiarity=None) -> np.ndarray:
        """Calibrated P(classes[1]) of a binary predictor (``familiar``: each row's familiarity verdict,
        needed by a map that is by familiarity; ``familiarity``: its score, by a map by tiers)."""
        return self.calibration(self.proba(X)[:, 1], familiar, familiarity)

    def predict(self, X) -> np.ndarray:
        return np.asarray(self.classes)[np.argmax(self.proba(X), axis=1)]

    def save(self, path: Path) -> Path:
        """``path`` (.joblib or .pt by kind) and ``path``.json, both written atomically."""
        path = Path(path)
        header = {"schema": PREDICTOR_SCHEMA, "version": PREDICTOR_VERSION, "kind": self.kind,
                  "feature_names": list(self.feature_names), "classes": [_plain(c) for c in self.classes],
                  "calibration": self.calibration.to_dict(), "info": self.info, "model_file": path.name}
        if self.kind == "mlp":
            artifacts.save_torch(self.model.state(), path)
        else:
            with artifacts.atomic_path(path, suffix=".joblib") as tmp:
                joblib.dump(self.model, tmp)
        artifacts.write_json(header, header_path(path))
        return path

    @classmethod
    def load(cls, path: Path) -> "Predictor":
        path = Path(path)
        hp = header_path(path)
        header = read_versioned_json(hp, PREDICTOR_SCHEMA, PREDICTOR_VERSION, "predictor header")
        classes = np.asarray(header["classes"])
        if header["kind"] == "mlp":
            model = TorchMLPClassifier.from_state(torch.load(path, weights_only=True), classes)
        else:
            model = joblib.load(path)
        return cls(header["kind"], model, header["feature_names"], list(header["classes"]),
                   Calibration(**header["calibration"]), header.get("info", {}))


def read_versioned_json(path: Path, schema: str, version: int, what: str) -> dict:
    """A JSON document that names its schema and version; anything else is an ArtifactError naming ``path``."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise artifacts.ArtifactError(f"{path}: {what} not found (run dvc repro predict_obstacles)") from None
    except json.JSONDecodeError as exc:
        raise artifacts.ArtifactError(f"{path}: not a {what} ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != schema or doc.get("version") != version:
        found = (doc.get("schema"), doc.get("version")) if isinstance(doc, dict) else (None, None)
        raise artifacts.ArtifactError(f"{path}: expected {schema} v{version}, found {found[0]!r} v{found[1]!r}")
    return doc


def header_path(path: Path) -> Path:
    return Path(path).with_name(Path(path).name + ".json")


def _plain(v):
    return v.item() if isinstance(v, np.generic) else v

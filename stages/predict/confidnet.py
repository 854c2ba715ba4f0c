"""ConfidNet-style learned confidence (Corbière, Thome, Bar-Hen, Cord & Pérez, NeurIPS 2019,
"Addressing failure prediction by learning model confidence").

A small MLP regresses, from a classifier's penultimate features, the classifier's *true-class
probability* (TCP): the probability it gave the correct label. TCP is high on right predictions and low
on wrong ones even where the maximum softmax probability is high on both, which is the paper's point.
The network ends in a sigmoid and is trained with the mean squared error to TCP, as in the paper; unlike
the paper it is a separate regressor on stored features rather than a branch fine-tuned with the
classifier's encoder, so the classifier itself is never touched.

Higher output = more likely correct, the orientation :mod:`stages.predict.risk` expects.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_array, check_consistent_length, check_is_fitted
from torch import nn

from stages.artifacts import save_torch
from stages.predict.risk import as_correct, as_scores


def true_class_probability(p_positive, label) -> np.ndarray:
    """TCP of a binary classifier: p(class 1) where the true label is 1, 1 − p(class 1) where it is 0.

    Parameters
    ----------
    p_positive : array_like (n,) of float in [0, 1], the classifier's probability of class 1
    label : array_like (n,) of bool or 0/1, the true labels

    Raises
    ------
    ValueError
        Naming the argument, for mismatched lengths, labels other than 0/1, or probabilities outside [0, 1].
    """
    y = as_correct(label, "label")
    p = as_scores(p_positive, "p_positive", y.size, probability=True)
    return np.where(y, p, 1.0 - p)


def _mlp(n_features: int, hidden: tuple[int, ...], seed: int) -> nn.Sequential:
    """The network, its initial weights drawn from ``seed`` without advancing the global torch RNG."""
    widths = (n_features, *hidden)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        layers: list[nn.Module] = []
        for w_in, w_out in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(w_in, w_out), nn.ReLU()]
        return nn.Sequential(*layers, nn.Linear(widths[-1], 1))   # a logit; the sigmoid is applied outside


class ConfidNet(BaseEstimator):
    """MLP from features to the classifier's TCP, sigmoid output, MSE loss, Adam.

    Features are standardised with the mean and standard deviation of the rows seen in fit (a feature
    constant there gets standard deviation 1, so it maps to 0 rather than to a division by zero).

    Determinism: the initial weights come from ``seed``, drawn inside ``torch.random.fork_rng`` so the
    caller's global torch RNG is left as it was (in fit and in loading), and the batch order from a
    ``torch.Generator`` seeded with it; on one CPU thread a fit is then repeatable bit for bit. The
    thread count is the caller's choice.

    Parameters
    ----------
    hidden : tuple of int, default (256,), widths of the hidden ReLU layers; () is a logistic regression
    epochs : int, default 30
    lr : float, default 1e-3, Adam's learning rate
    batch_size : int, default 256
    weight_decay : float, default 0.0, Adam's L2 penalty
    seed : int, default 0

    Attributes
    ----------
    model_ : torch.nn.Sequential, in eval mode after fit
    mean_, std_ : torch.Tensor (d,) float32, the standardisation
    n_features_in_ : int
    history_ : list of float, the mean training loss of each epoch
    """

    def __init__(self, hidden: tuple[int, ...] = (256,), epochs: int = 30, lr: float = 1e-3,
                 batch_size: int = 256, weight_decay: float = 0.0, seed: int = 0):
        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.batch_size = batch_size
        self.weight_decay = weight_decay
        self.seed = seed

    def _check_params(self) -> None:
        def positive_int(v) -> bool:
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1

        if not (isinstance(self.hidden, (tuple, list)) and all(positive_int(h) for h in self.hidden)):
            raise ValueError(f"hidden must be a tuple of ints ≥ 1, got {self.hidden!r}")
        for name in ("epochs", "batch_size"):
            if not positive_int(getattr(self, name)):
                raise ValueError(f"{name} must be an int ≥ 1, got {getattr(self, name)!r}")
        if not (isinstance(self.lr, (int, float)) and self.lr > 0):
            raise ValueError(f"lr must be a number > 0, got {self.lr!r}")
        if not (isinstance(self.weight_decay, (int, float)) and self.weight_decay >= 0):
            raise ValueError(f"weight_decay must be a number ≥ 0, got {self.weight_decay!r}")
        if not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"seed must be an int, got {self.seed!r}")

    def _standardised(self, X) -> torch.Tensor:
        X = check_array(X, dtype=np.float32, input_name="X")   # refuses NaN and infinity, naming X
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} features, but {type(self).__name__} was fitted with "
                             f"{self.n_features_in_}")
        return (torch.from_numpy(X) - self.mean_) / self.std_

    def fit(self, X, tcp):
        """Train on features ``X`` (n, d) and the classifier's true-class probabilities ``tcp`` (n,) in [0, 1]."""
        self._check_params()
        X = check_array(X, dtype=np.float32, input_name="X")
        check_consistent_length(X, tcp)
        target = torch.from_numpy(as_scores(tcp, "tcp", len(X), probability=True).astype(np.float32))
        x = torch.from_numpy(X)
        self.n_features_in_ = X.shape[1]
        self.mean_ = x.mean(dim=0)
        std = x.std(dim=0, unbiased=False)
        self.std_ = torch.where(std > 0, std, torch.ones_like(std))
        x = (x - self.mean_) / self.std_
        self.model_ = _mlp(self.n_features_in_, tuple(self.hidden), int(self.seed))
        gen = torch.Generator().manual_seed(int(self.seed))
        opt = torch.optim.Adam(self.model_.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        self.model_.train()
        self.history_ = []
        for _ in range(self.epochs):
            total = 0.0
            for idx in torch.randperm(len(x), generator=gen).split(self.batch_size):
                loss = nn.functional.mse_loss(torch.sigmoid(self.model_(x[idx]).squeeze(1)), target[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(idx)
            self.history_.append(total / len(x))
        self.model_.eval()
        return self

    @torch.no_grad()
    def predict(self, X, batch_size: int = 4096) -> np.ndarray:
        """Predicted TCP of each row: ndarray (n,) of float64 in [0, 1], higher = more likely correct."""
        check_is_fitted(self, "model_")
        x = self._standardised(X)
        out = [torch.sigmoid(self.model_(xb).squeeze(1)) for xb in x.split(batch_size)]
        return torch.cat(out).double().numpy()

    def to_state(self) -> dict:
        """The fitted model as plain data and tensors.

        Keys ``config`` (the constructor's parameters), ``n_features_in``, ``mean``, ``std`` and
        ``weights`` (the network's state dict): all that ``torch.load(weights_only=True)`` accepts.
        """
        check_is_fitted(self, "model_")
        # Python scalars, not numpy ones: weights_only loading refuses numpy types.
        config = {"hidden": [int(h) for h in self.hidden], "epochs": int(self.epochs), "lr": float(self.lr),
                  "batch_size": int(self.batch_size), "weight_decay": float(self.weight_decay),
                  "seed": int(self.seed)}
        return {"config": config,
                "n_features_in": int(self.n_features_in_), "mean": self.mean_.clone(), "std": self.std_.clone(),
                "weights": {k: v.clone() for k, v in self.model_.state_dict().items()}}

    @classmethod
    def from_state(cls, state: dict) -> ConfidNet:
        """Rebuild a fitted ConfidNet from :meth:`to_state` (without its training ``history_``)."""
        cfg = dict(state["config"])
        cfg["hidden"] = tuple(cfg["hidden"])
        net = cls(**cfg)
        net.n_features_in_ = int(state["n_features_in"])
        net.mean_, net.std_ = state["mean"], state["std"]
        net.model_ = _mlp(net.n_features_in_, net.hidden, int(net.seed))
        net.model_.load_state_dict(state["weights"])
        net.model_.eval()
        return net

    def save(self, path: Path) -> Path:
        """Write :meth:`to_state` with ``torch.save``, atomically and byte-reproducibly."""
        return save_torch(self.to_state(), path)

    @classmethod
    def load(cls, path: Path) -> ConfidNet:
        """Read a file written by :meth:`save`, with ``weights_only=True`` (tensors and plain data only)."""
        return cls.from_state(torch.load(Path(path), map_location="cpu", weights_only=True))

"""How the performance predictor's calibration map is fitted: one map for every frame (``pooled``), one
per familiarity verdict (``familiarity``), or one per familiarity tier (``familiarity_tiers_<k>``: each
verdict's frames in k equal-count tiers of their familiarity score; :class:`stages.predict.models.Calibration`),
chosen by the expected calibration error cross-validated by path on the calibration rows.

Under shift the same raw score means a lower accuracy (the classifier's accuracy per role and
verdict is in the record, ``metrics/predict_obstacles.json`` at ``performance.calibration_cv``). A
pooled map fitted on both worlds averages them; a map per verdict
can follow each, if the verdict separates them. Which holds is measured, not assumed: each path fold's
rows get the map fitted on the other folds' rows, and the rule with the lower mean ECE over the roles
(each role's ECE, then their mean, so the larger role does not outvote the other) is chosen; a tie
keeps the simpler map (the earlier of :data:`RULES`).

Domain-agnostic: scores, outcomes, verdicts, role labels and path groups in.
"""
from __future__ import annotations

import logging

import numpy as np
from sklearn.model_selection import GroupKFold

from stages.predict import risk
from stages.predict.models import Calibration

log = logging.getLogger(__name__)
RULES = ("pooled", "familiarity", "familiarity_tiers")


TIERS_PREFIX = "familiarity_tiers_"


def tier_names(tiers: tuple[int, ...]) -> tuple[str, ...]:
    """The by-tiers candidates, one per tier count k: ``familiarity_tiers_<k>``."""
    return tuple(f"{TIERS_PREFIX}{k}" for k in tiers)


def rule_names(tiers: tuple[int, ...] = ()) -> tuple[str, ...]:
    """The candidate maps: pooled, by verdict, and by verdict and ``k`` familiarity tiers for each k."""
    return ("pooled", "familiarity", *tier_names(tiers))


def parse_rule(rule: str) -> tuple[str, int]:
    """(rule, tiers) of a candidate name: ``familiarity_tiers_3`` → (familiarity_tiers, 3), ``pooled`` →
    (pooled, 1)."""
    if rule in ("pooled", "familiarity"):
        return rule, 1
    k = rule[len(TIERS_PREFIX):] if rule.startswith(TIERS_PREFIX) else ""
    if not (k.isdigit() and int(k) >= 2):
        raise ValueError(f"calibration_by must be one of {', '.join(RULES)} (tiers: {TIERS_PREFIX}<k>, "
                         f"k ≥ 2), got {rule!r}")
    return "familiarity_tiers", int(k)


def fit_rule(rule: str, method: str, score: np.ndarray, correct: np.ndarray, familiar: np.ndarray,
             familiarity: np.ndarray) -> Calibration:
    """The calibration map of ``rule`` (a :func:`rule_names` name) fitted on these rows."""
    base, tiers = parse_rule(rule)
    return Calibration.fit(method, score, correct, None if base == "pooled" else familiar, familiarity, tiers)


def cross_validated_ece(rule: str, method: str, score: np.ndarray, correct: np.ndarray, familiar: np.ndarray,
                        familiarity: np.ndarray, role: np.ndarray, groups: np.ndarray, folds: int) -> dict[str, float]:
    """Per role, the ECE of out-of-fold calibrated scores (path folds), and their mean (``mean``)."""
    pred = np.empty(len(score))
    for train, held in GroupKFold(n_splits=folds).split(score, groups=groups):
        cal = fit_rule(rule, method, score[train], correct[train], familiar[train], familiarity[train])
        pred[held] = cal(score[held], familiar[held], familiarity[held])
    out = {str(r): risk.expected_calibration_error(correct[role == r], np.clip(pred[role == r], 0, 1))
           for r in np.unique(role)}
    out["mean"] = float(np.mean(list(out.values())))
    return out


def choose_calibration(method: str, score: np.ndarray, correct: np.ndarray, familiar: np.ndarray,
                       familiarity: np.ndarray, role: np.ndarray, groups: np.ndarray, folds: int,
                       candidates: tuple[str, ...] = rule_names((2,))) -> tuple[str, dict]:
    """The candidate (:func:`rule_names`) with the lowest cross-validated mean ECE (the earlier one on
    a tie; the first where the rows hold fewer than two paths), and the record: each candidate's ECEs
    and the accuracy per role and verdict. Every argument holds the calibration rows only."""
    score, correct = np.asarray(score, np.float64), np.asarray(correct, bool)
    familiar, role, groups = np.asarray(familiar, bool), np.asarray(role), np.asarray(groups)
    familiarity = np.asarray(familiarity, np.float64)
    folds = min(folds, len(np.unique(groups)))
    if folds < 2:
        log.warning("calibration: %d path(s) in the calibration rows, too few to cross-validate: %s",
                    len(np.unique(groups)), candidates[0])
        return candidates[0], {}
    record = {rule: {k: round(v, 4) for k, v in cross_validated_ece(rule, method, score, correct, familiar,
                                                                    familiarity, role, groups, folds).items()}
              for rule in candidates}
    record["accuracy"] = {str(r): {v: None if not m.any() else round(float(correct[m].mean()), 4)
                                   for v, m in (("familiar", (role == r) & familiar),
                                                ("unfamiliar", (role == r) & ~familiar))}
                          for r in np.unique(role)}
    chosen = min(candidates, key=lambda r: record[r]["mean"])
    log.info("calibration: path-CV ECE %s → %s", record, chosen)
    return chosen, record

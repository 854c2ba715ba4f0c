"""How the performance predictor's calibration map is fitted: one map for every frame (``pooled``), one
per familiarity verdict (``familiarity``), one per familiarity tier (``familiarity_tiers_<k>``: each
verdict's frames in k equal-count tiers of their familiarity score), or one logistic map of the score
and the familiarity score (``familiarity_logistic``; :class:`stages.predict.models.Calibration`), chosen
by the expected calibration error on the calibration rows of a map fitted on others.

Under shift the same raw score means a lower accuracy (the classifier's accuracy per role and
verdict is in the record, ``metrics/predict_obstacles.json`` at ``performance.calibration_cv``). A
pooled map fitted on both worlds averages them; a map per verdict
can follow each, if the verdict separates them. Which holds is measured, not assumed: each path fold's
rows get the map fitted on the other folds' rows, and the rule with the lower mean ECE over the roles
(each role's ECE, then their mean, so the larger role does not outvote the other) is chosen; a tie
keeps the simpler map (the earlier of :data:`RULES`).

Two ways to hold rows out (``criterion``): ``path_cv``, path folds over all the calibration rows, asks
how well a map interpolates between the worlds it was fitted on; ``transfer``, each role scored by the
map fitted on the other roles alone (the train world's calibrate paths by the map of the shift world,
and back), asks how well it carries to a world it never saw, which is what the test world is to the
deployed map. Both are recorded; ``transfer`` needs two roles or more. Measured here, it is not the
default: on the obstacle worlds it chose the logistic map, which carried best from the train world
to the shift world and worse to the test world and holdout, and left the analyzer no threshold it
could guarantee on calibrate (docs/results/predictors_and_analyzer.md, "calibration").

Domain-agnostic: scores, outcomes, verdicts, role labels and path groups in.
"""
from __future__ import annotations

import logging

import numpy as np
from sklearn.model_selection import GroupKFold

from stages.predict import risk
from stages.predict.models import Calibration

log = logging.getLogger(__name__)
RULES = ("pooled", "familiarity", "familiarity_tiers", "familiarity_logistic")
CRITERIA = ("transfer", "path_cv")


TIERS_PREFIX = "familiarity_tiers_"


def tier_names(tiers: tuple[int, ...]) -> tuple[str, ...]:
    """The by-tiers candidates, one per tier count k: ``familiarity_tiers_<k>``."""
    return tuple(f"{TIERS_PREFIX}{k}" for k in tiers)


def rule_names(tiers: tuple[int, ...] = ()) -> tuple[str, ...]:
    """The candidate maps: pooled, by verdict, by verdict and ``k`` familiarity tiers for each k, and
    logistic in the familiarity score."""
    return ("pooled", "familiarity", *tier_names(tiers), "familiarity_logistic")


def parse_rule(rule: str) -> tuple[str, int]:
    """(rule, tiers) of a candidate name: ``familiarity_tiers_3`` → (familiarity_tiers, 3), ``pooled`` →
    (pooled, 1)."""
    if rule in ("pooled", "familiarity", "familiarity_logistic"):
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
    if base == "familiarity_logistic":      # its own map: ``method`` shapes the others only
        return Calibration.fit_familiarity_logistic(score, correct, familiarity)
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


def transfer_ece(rule: str, method: str, score: np.ndarray, correct: np.ndarray, familiar: np.ndarray,
                 familiarity: np.ndarray, role: np.ndarray) -> dict[str, float]:
    """Per role, the ECE of the map fitted on the other roles' rows alone, and their mean (``mean``)."""
    out = {}
    for r in np.unique(role):
        held, train = role == r, role != r
        cal = fit_rule(rule, method, score[train], correct[train], familiar[train], familiarity[train])
        out[str(r)] = risk.expected_calibration_error(correct[held], np.clip(cal(score[held], familiar[held],
                                                                                 familiarity[held]), 0, 1))
    out["mean"] = float(np.mean(list(out.values())))
    return out


def choose_calibration(method: str, score: np.ndarray, correct: np.ndarray, familiar: np.ndarray,
                       familiarity: np.ndarray, role: np.ndarray, groups: np.ndarray, folds: int,
                       candidates: tuple[str, ...] = rule_names((2,)), criterion: str = "path_cv"
                       ) -> tuple[str, dict]:
    """The candidate (:func:`rule_names`) with the lowest held-out mean ECE by ``criterion`` (the
    earlier one on a tie; the first where the rows hold fewer than two paths; ``path_cv`` where they
    hold one role), and the record: each candidate's path-CV ECEs (and, where the rows hold two roles
    or more, its ``transfer`` ECEs, whichever criterion chooses), the criterion used and the accuracy
    per role and verdict. Every argument holds the calibration rows only."""
    if criterion not in CRITERIA:
        raise ValueError(f"calibration_choice must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    score, correct = np.asarray(score, np.float64), np.asarray(correct, bool)
    familiar, role, groups = np.asarray(familiar, bool), np.asarray(role), np.asarray(groups)
    familiarity = np.asarray(familiarity, np.float64)
    folds = min(folds, len(np.unique(groups)))
    if folds < 2:
        log.warning("calibration: %d path(s) in the calibration rows, too few to cross-validate: %s",
                    len(np.unique(groups)), candidates[0])
        return candidates[0], {}
    several_roles = len(np.unique(role)) >= 2
    if criterion == "transfer" and not several_roles:
        log.warning("calibration: one role in the calibration rows, nothing to transfer to: path_cv")
        criterion = "path_cv"
    record = {}
    for rule in candidates:
        try:
            record[rule] = {k: round(v, 4) for k, v in cross_validated_ece(rule, method, score, correct, familiar,
                                                                           familiarity, role, groups, folds).items()}
            if several_roles:
                record[rule]["transfer"] = {k: round(v, 4) for k, v in transfer_ece(
                    rule, method, score, correct, familiar, familiarity, role).items()}
        except ValueError as exc:        # e.g. a logistic map on rows that are all right
            log.warning("calibration: %s left out: %s", rule, exc)
            record.pop(rule, None)
    fitted = [r for r in candidates if r in record]
    record["criterion"] = criterion
    record["accuracy"] = {str(r): {v: None if not m.any() else round(float(correct[m].mean()), 4)
                                   for v, m in (("familiar", (role == r) & familiar),
                                                ("unfamiliar", (role == r) & ~familiar))}
                          for r in np.unique(role)}
    chosen = min(fitted, key=lambda r: (record[r]["transfer"] if criterion == "transfer" else record[r])["mean"])
    log.info("calibration: held-out ECE (%s) %s → %s", criterion, record, chosen)
    return chosen, record

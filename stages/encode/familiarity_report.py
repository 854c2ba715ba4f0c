"""Which frames each familiarity score is judged on, and the window figures: the report side.

Tasks compare an in-distribution frame set (the positive class) with an out-of-distribution one,
each named ``<out>_vs_<in>``. Report tasks read report roles only (holdout, test, fault_holdout,
fault_test); the two choose tasks (``shift_vs_calibrate``, ``fault_vs_calibrate``) show what the
choices saw and sit apart, under ``choose``. No rule names a property or a fault mode for a *choice*;
the report splits by them so a reader sees where a shift is detectable at all.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from stages.encode import window
from stages.encode.familiarity import detection_scores

# Properties whose test-world paths render their own ground (snow, lava, sand): in the test world they
# differ from the train world only in the obstacles and the layout.
OWN_GROUND_PROPERTIES = ("snow", "lava_ground", "sand_ground")


def task_masks(meta: pd.DataFrame) -> tuple[dict, dict]:
    """(report tasks, choose tasks): name -> (in mask, out mask)."""
    role = meta["role"].to_numpy()
    fault = meta["fault"].to_numpy().astype(bool)
    prop = meta["property"].to_numpy()
    mode = meta["fault_mode"].to_numpy()
    hold, test = role == "holdout", role == "test"
    fault_hold = (role == "fault_holdout") & fault
    fault_test = (role == "fault_test") & fault
    report = {"test_vs_holdout": (hold, test), "fault_vs_holdout": (hold, fault_hold),
              "fault_vs_test": (test, fault_test)}
    for m in sorted(set(mode[fault_hold])):
        report[f"fault_{m}_vs_holdout"] = (hold, fault_hold & (mode == m))
    for m in sorted(set(mode[fault_test])):
        report[f"fault_{m}_vs_test"] = (test, fault_test & (mode == m))
    own = np.isin(prop, OWN_GROUND_PROPERTIES)
    report["test_own_ground_vs_holdout"] = (hold, test & own)
    report["test_other_ground_vs_holdout"] = (hold, test & ~own)
    for p in sorted(set(prop[test])):
        report[f"test_{p}_vs_holdout_{p}"] = (hold & (prop == p), test & (prop == p))
    return report, choose_masks(meta)


def choose_masks(meta: pd.DataFrame) -> dict:
    """The choose tasks: name -> (calibrate mask, out mask). Needs role and fault (and condition,
    for the shift world's two halves)."""
    role = meta["role"].to_numpy()
    fault = meta["fault"].to_numpy().astype(bool)
    shift = role == "shift"
    cond = meta["condition"].to_numpy() != "none" if "condition" in meta else np.zeros(len(meta), bool)
    return {"shift_vs_calibrate": (role == "calibrate", shift),
            "shift_objects_vs_calibrate": (role == "calibrate", shift & ~cond),
            "shift_condition_vs_calibrate": (role == "calibrate", shift & cond),
            "fault_vs_calibrate": (role == "calibrate", (role == "fault_calibrate") & fault)}


def choice_sets(meta: pd.DataFrame) -> list[np.ndarray]:
    """The out-of-distribution sets every choice of the familiarity score is judged on, each against
    calibrate: the shift world's new objects alone, its new objects under its condition, and the
    calibrate fault episodes' broken frames (the ones that have frames)."""
    choose = choose_masks(meta)
    names = ("shift_objects_vs_calibrate", "shift_condition_vs_calibrate", "fault_vs_calibrate")
    return [choose[n][1] for n in names if choose[n][1].any()]


def detection_tasks(scores: dict[str, np.ndarray], meta: pd.DataFrame) -> dict:
    """task -> score -> detection_scores, for every task with frames on both sides; choose tasks
    under the key ``choose``."""
    report, choose = task_masks(meta)
    out: dict = {}
    for name, (inside, outside) in report.items():
        if inside.any() and outside.any():
            out[name] = {s: detection_scores(v[inside], v[outside]) for s, v in scores.items()}
    out["choose"] = {name: {s: detection_scores(v[i], v[o]) for s, v in scores.items()}
                     for name, (i, o) in choose.items() if i.any() and o.any()}
    return out


PAIRED_TASKS = ("test_vs_holdout", "fault_vs_holdout", "test_own_ground_vs_holdout")


def _auroc(y: np.ndarray, s: np.ndarray) -> float | None:
    """Detection AUROC, in-distribution positive (None with one class)."""
    return float(roc_auc_score(y, s)) if 0 < y.sum() < len(y) else None


def paired_against_baselines(scores: dict[str, np.ndarray], meta: pd.DataFrame, baselines: tuple[str, ...],
                             n_boot: int, seed: int) -> dict:
    """task -> baseline -> familiarity's AUROC minus the baseline's, with a paired path-bootstrap
    interval (:func:`stages.bootstrap.paired_auroc_difference`: paired_difference's resamples,
    vectorised), on the report tasks of :data:`PAIRED_TASKS`."""
    from stages import bootstrap

    report, _ = task_masks(meta)
    key = _path_key(meta)
    out = {}
    for task in PAIRED_TASKS:
        inside, outside = report.get(task, (np.zeros(len(meta), bool),) * 2)
        rows = inside | outside
        if not (inside.any() and outside.any()):
            continue
        y = inside[rows]
        counts, _ = bootstrap.group_resample_counts(key[rows], n_boot, seed)     # one set of resamples per task
        out[task] = {b: bootstrap.paired_auroc_difference(y, scores["familiarity"][rows], scores[b][rows],
                                                          key[rows], n_boot, seed=seed, counts=counts)
                     for b in baselines if b in scores}
    return out


def _path_key(meta: pd.DataFrame) -> np.ndarray:
    return (meta["world"].astype(str) + "/" + meta["path"].astype(str)).to_numpy()


@dataclass(frozen=True)
class _Paths:
    """What every window of a report reads, computed once: each frame's path key and step, and the
    path sets (report roles and choose roles; name -> frame mask). A fault episode's frames are its
    faulty ones: its window starts at its knock."""

    key: np.ndarray
    step: np.ndarray
    sets: dict

    @classmethod
    def of(cls, meta: pd.DataFrame) -> "_Paths":
        role = meta["role"].to_numpy()
        fault = meta["fault"].to_numpy().astype(bool)
        own = np.isin(meta["property"].to_numpy(), OWN_GROUND_PROPERTIES)
        choose = choose_masks(meta)
        sets = {"holdout": role == "holdout", "test": role == "test", "calibrate": role == "calibrate",
                "test_own_ground": (role == "test") & own, "test_other_ground": (role == "test") & ~own,
                "fault_holdout": (role == "fault_holdout") & fault,
                "shift_objects": choose["shift_objects_vs_calibrate"][1],
                "shift_condition": choose["shift_condition_vs_calibrate"][1],
                "fault_calibrate": choose["fault_vs_calibrate"][1]}
        return cls(_path_key(meta), meta["step"].to_numpy(), sets)

    @property
    def calibrate_paths(self) -> int:
        return int(len(np.unique(self.key[self.sets["calibrate"]])))

    def windows(self, familiarity: np.ndarray, n: int, names: tuple[str, ...]) -> dict[str, pd.DataFrame]:
        """window.window_scores of each named set's paths; the KS reference is the calibrate frames (a
        calibrate path's without its own frames)."""
        cal = self.sets["calibrate"]
        return {name: window.window_scores(familiarity[m], self.key[m], self.step[m], n, familiarity[cal],
                                           self.key[cal] if name == "calibrate" else None)
                for name in names for m in [self.sets[name]] if m.any()}

    def running(self, familiarity: np.ndarray, name: str, n: int, aggregate: str) -> pd.DataFrame:
        """window.running_scores of the named set's paths (the same reference)."""
        m, cal = self.sets[name], self.sets["calibrate"]
        return window.running_scores(familiarity[m], self.key[m], self.step[m], n, aggregate, familiarity[cal],
                                     self.key[cal] if name == "calibrate" else None)

    def check(self, aggregate: str) -> None:
        if aggregate == "ks" and self.calibrate_paths < 2:
            raise ValueError("window aggregate 'ks' needs at least 2 calibrate paths (each calibrate path is "
                             f"tested against the others), got {self.calibrate_paths}: use window_aggregate "
                             "mean or auto")


CHOOSE_WINDOW_SETS = ("shift_objects", "shift_condition", "fault_calibrate")


def choose_window_aggregate(familiarity: np.ndarray, meta: pd.DataFrame, n: int) -> tuple[str, dict]:
    """The window aggregate a stream's verdict uses, chosen on the choose roles only: calibrate paths'
    first ``n`` frames against the shift world's paths (new objects; new objects under the new
    condition) and the calibrate fault episodes' (window.choose_aggregate). Returns it and the table."""
    paths = _Paths.of(meta)
    if paths.calibrate_paths < 2:          # a KS window of calibrate needs another calibrate path to test against
        return "mean", {}
    w = paths.windows(familiarity, n, ("calibrate",) + CHOOSE_WINDOW_SETS)
    outs = [w[s] for s in CHOOSE_WINDOW_SETS if s in w]
    if not outs:
        return "mean", {}
    return window.choose_aggregate(w["calibrate"], outs)


WINDOW_BASELINES = ("ks_softmax", "mmd_topics")
# the window report's tasks: (task, the out-of-distribution paths), holdout paths the other side
WINDOW_TASKS = (("test_vs_holdout", "test"), ("fault_vs_holdout", "fault_holdout"),
                ("test_own_ground_vs_holdout", "test_own_ground"),
                ("test_other_ground_vs_holdout", "test_other_ground"))


def window_report(familiarity: np.ndarray, meta: pd.DataFrame, sizes: tuple[int, ...], false_alarm: float,
                  aggregate: str = "mean", detection_window: int | None = None,
                  p_blocked: np.ndarray | None = None, topics: np.ndarray | None = None) -> dict:
    """AUROC over paths of each path's first N frames (mean and KS), test paths and fault episodes
    against holdout paths, and the frames until detection at ``false_alarm`` of calibrate paths.

    A fault episode's window starts at its knock (its first faulty frame): the question is how fast
    the break is seen. The KS reference is the calibrate frames' familiarity. The headline ``auroc``
    and the detection use ``aggregate`` (the chosen one, :func:`choose_window_aggregate`); the
    detection runs the window a stream's verdict uses (``detection_window``; default the longest size).
    With the frames' ``p_blocked`` and ``topics``, each task also gets :func:`window_baselines`.
    """
    paths = _Paths.of(meta)
    paths.check(aggregate)
    base = {} if p_blocked is None or topics is None else window_baselines(meta, p_blocked, topics, sizes)
    out: dict = {}
    for n in sizes:
        w = paths.windows(familiarity, n, ("holdout", "test", "test_own_ground", "test_other_ground", "fault_holdout"))
        res = {}
        for task, out_set in WINDOW_TASKS:
            if "holdout" in w and out_set in w:
                res[task] = {agg: _auroc_in_vs_out(w["holdout"][agg].to_numpy(), w[out_set][agg].to_numpy())
                             for agg in window.AGGREGATES}
                # the headline key (familiarity_window.n<N>.test_vs_holdout.auroc): the chosen aggregate
                res[task]["auroc"] = res[task][aggregate]
                res[task]["paths_in"], res[task]["paths_out"] = int(len(w["holdout"])), int(len(w[out_set]))
                res[task].update(base.get(f"n{n}", {}).get(task, {}))
        out[f"n{n}"] = res
    n_det = detection_window or max(sizes)
    if paths.sets["calibrate"].any():
        # both aggregates' delays, the chosen one as the headline: KS needs a few frames before its
        # p-value can fall far, the mean alarms at once on a frame far out (the trade-off, in numbers)
        by = {agg: _detection(familiarity, paths, n_det, agg, false_alarm) for agg in window.AGGREGATES
              if agg != "ks" or paths.calibrate_paths >= 2}
        out["detection"] = by[aggregate]
        out["detection_by_aggregate"] = by
    return out


def window_baselines(meta: pd.DataFrame, p_blocked: np.ndarray, topics: np.ndarray, sizes: tuple[int, ...]) -> dict:
    """Failing Loudly's window tests as baselines of the window report (Rabanser et al. 2019): each
    path's first N frames against the calibrate frames, by a two-sided KS test on the classifier's
    softmax (``ks_softmax``, log p) and by the RBF MMD² of the topic layouts (``mmd_topics``, its
    negative; γ by the median heuristic on the calibrate frames). AUROC over paths as in
    :func:`window_report` (higher = more familiar, holdout paths the in-distribution side):
    ``{"n<N>": {task: {baseline: auroc}}}``."""
    paths = _Paths.of(meta)
    cal = paths.sets["calibrate"]
    if not cal.any():
        return {}
    p_blocked, topics = np.asarray(p_blocked, np.float64), np.asarray(topics, np.float64)
    ref_p, ref_t = p_blocked[cal], topics[cal]
    gamma = window.rbf_gamma(ref_t)
    yy = window.kernel_within(ref_t, gamma)

    def scores(name: str, n: int) -> dict[str, np.ndarray]:
        idx = np.flatnonzero(paths.sets[name])
        rows = [idx[r] for r in window.first_rows(paths.key[idx], paths.step[idx], n)]
        return {"ks_softmax": np.array([window.ks_log_p(p_blocked[r], ref_p, "two-sided") for r in rows]),
                "mmd_topics": -np.array([window.mmd2(topics[r], ref_t, gamma, yy) for r in rows])}

    out: dict = {}
    for n in sizes:
        w = {name: scores(name, n) for name in ("holdout",) + tuple(s for _, s in WINDOW_TASKS)
             if paths.sets[name].any()}
        out[f"n{n}"] = {task: {b: _auroc_in_vs_out(w["holdout"][b], w[s][b]) for b in WINDOW_BASELINES}
                        for task, s in WINDOW_TASKS if "holdout" in w and s in w}
    return out


def _auroc_in_vs_out(inside: np.ndarray, outside: np.ndarray) -> float:
    """AUROC of telling ``inside`` (higher = familiar) from ``outside`` by the score."""
    return float(roc_auc_score(np.r_[np.ones(len(inside)), np.zeros(len(outside))], np.r_[inside, outside]))


def _detection(familiarity: np.ndarray, paths: _Paths, n: int, aggregate: str, false_alarm: float) -> dict:
    runs = {name: paths.running(familiarity, name, n, aggregate)
            for name in ("calibrate", "holdout", "test", "test_own_ground", "test_other_ground", "fault_holdout")
            if paths.sets[name].any()}
    out = {"window": n, "false_alarm": false_alarm, "aggregate": aggregate}
    for name in ("test", "test_own_ground", "test_other_ground", "fault_holdout"):
        if name in runs:
            out[name] = window.detection_delay(runs["calibrate"], runs[name], false_alarm, runs.get("holdout"))
    return out


def stream_threshold(familiarity: np.ndarray, meta: pd.DataFrame, n: int, false_alarm: float,
                     aggregate: str = "mean") -> float:
    """The threshold a stream of frames is judged by (``caml assess DIR``): the one at which
    ``false_alarm`` of the calibrate paths ever alarm over a window of ``n`` frames, by ``aggregate``."""
    paths = _Paths.of(meta)
    paths.check(aggregate)
    if not paths.sets["calibrate"].any():
        return float("-inf")
    return window.alarm_threshold(paths.running(familiarity, "calibrate", n, aggregate), false_alarm)


def ablation_table(model, p: dict[str, np.ndarray], meta: pd.DataFrame,
                   tasks: tuple[str, ...] = ("shift_objects_vs_calibrate", "shift_condition_vs_calibrate",
                                             "fault_vs_calibrate", "test_vs_holdout", "fault_vs_holdout"),
                   pooled_p: dict[str, np.ndarray] | None = None) -> pd.DataFrame:
    """AUROC of the chosen combination, of it without each chosen channel (one removed at a time),
    of it against one pooled reference instead of its regions (``pooled_p``: those p-values), and of
    each candidate channel alone, on the choose tasks (where the choice was made) and the report
    tasks (after it). ``p``: every frame's p-value per channel (NoveltyModel.p_values)."""
    rep, choose = task_masks(meta)
    masks = {**choose, **rep}
    variants = [("chosen", model.channels, p)]
    if len(model.channels) > 1:
        variants += [(f"without_{c}", tuple(x for x in model.channels if x != c), p) for c in model.channels]
    if pooled_p is not None:
        variants += [("without_regions", model.channels, pooled_p)]
    variants += [(f"only_{c}", (c,), p) for c in p]
    rows = []
    for name, chans, pv in variants:
        fam = model.combine(pv, chans)
        row = {"variant": name, "channels": "+".join(chans), "rule": model.rule}
        for t in tasks:
            if t in masks and masks[t][0].any() and masks[t][1].any():
                i, o = masks[t]
                row[t] = detection_scores(fam[i], fam[o])["auroc"]
        rows.append(row)
    return pd.DataFrame(rows)

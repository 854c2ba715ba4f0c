"""The results pages, written from the committed metrics and plots files, so no figure can drift.

Reads the templates docs/results/templates/<page>.md and the committed metrics/*.json and
plots/**/*.csv; writes docs/results/<page>.md and the README's headline table (between
``<!-- report:headline -->`` and ``<!-- /report -->``). A template is prose with two markers:

* ``{{table:NAME}}``: the Markdown table ``TABLES[NAME]`` builds (one function per table below);
* ``{{value:FILE/key/key|FORMAT}}``: one value of metrics/FILE.json, formatted by ``FORMAT``
  (a name in ``FORMATS`` or a Python format spec; a list is joined by commas).

A missing file or key is an error naming both; the only sections allowed to be absent are the
ones marked optional here, which the committed files before issue 23's rerun do not have yet
(``captures_over_seeds``, metrics/train_pursuit_residual.json, each variant's ``seeds``): they
render as "—".

    python -m scripts.report           # write the pages and the README's headline table
    python -m scripts.report --check   # write nothing; exit 1 naming each file that differs
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
TEMPLATES = Path("docs/results/templates")
PAGES = Path("docs/results")
README = Path("README.md")
HEADLINE = re.compile(r"(<!-- report:headline -->\n)(.*?)(<!-- /report -->)", re.S)
MARKER = re.compile(r"\{\{(table|value):([^}|]+)(?:\|([^}]+))?\}\}")
DASH = "—"


class ReportError(KeyError):
    """A metrics or plots file, or a key in one, that the report needs and cannot find."""

    def __str__(self) -> str:
        return str(self.args[0])


class Node(Mapping):
    """A metrics dict that says which file and key path it is when a key is missing."""

    def __init__(self, data: dict, file: str, path: tuple = ()):
        self.data, self.file, self.path = data, file, path

    def __getitem__(self, key):
        if key not in self.data:
            where = "/".join(map(str, self.path + (key,)))
            raise ReportError(f"{self.file}: no key {where!r} (rerun the stage that writes it, then "
                              "python -m scripts.report)")
        value = self.data[key]
        return Node(value, self.file, self.path + (key,)) if isinstance(value, dict) else value

    def __iter__(self) -> Iterator:
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


class Sources:
    """The committed metrics and plots files under ``root``, read once each."""

    def __init__(self, root: Path = ROOT):
        self.root, self._cache = Path(root), {}

    def _path(self, rel: str) -> Path:
        path = self.root / rel
        if not path.is_file():
            raise ReportError(f"{rel}: missing (rerun the stage that writes it, or `dvc pull`)")
        return path

    def metrics(self, stem: str, optional: bool = False) -> Node | None:
        rel = f"metrics/{stem}.json"
        if optional and rel not in self._cache and not (self.root / rel).is_file():
            return None
        return self.json_file(rel)

    def json_file(self, rel: str) -> Node:
        """A committed JSON file: a stage's metrics, or a check under plots/checks/."""
        if rel not in self._cache:
            self._cache[rel] = Node(json.loads(self._path(rel).read_text()), rel)
        return self._cache[rel]

    def csv(self, rel: str, columns: tuple = ()) -> pd.DataFrame:
        if rel not in self._cache:
            self._cache[rel] = pd.read_csv(self._path(rel))
        table = self._cache[rel]
        missing = [c for c in columns if c not in table.columns]
        if missing:
            raise ReportError(f"{rel}: no column {missing[0]!r}")
        return table


# ---- formats ----------------------------------------------------------------------------------

def missing(x) -> bool:
    """No value: None, or a CSV cell read as NaN."""
    return x is None or (isinstance(x, float) and np.isnan(x))


def f2(x) -> str:
    return DASH if missing(x) else f"{x:.2f}"


def f3(x) -> str:
    return DASH if missing(x) else f"{x:.3f}"


def n(x) -> str:
    return DASH if missing(x) else f"{int(x):,}"


def pct(x, digits: int = 1) -> str:
    return DASH if missing(x) else f"{100 * x:.{digits}f} %"


def pval(x) -> str:
    """A p-value: 0.0 is an underflow below double precision, not zero."""
    if x is None:
        return DASH
    return "< 1e-300" if x == 0 else (f"{x:.2f}" if x >= 0.01 else f"{x:.1e}")


def ci(d: Mapping, fmt: Callable = lambda v: f"{v:+.3f}") -> str:
    """A mean with its interval, or "—"."""
    return DASH if missing(d.get("mean")) else f"{fmt(d['mean'])} [{fmt(d['ci_low'])}, {fmt(d['ci_high'])}]"


FORMATS = {"f2": f2, "f3": f3, "n": n, "pct": pct, "pct0": lambda x: pct(x, 0), "p": pval,
           "x": lambda x: f"{x:.2f}×", "s": str}


def fmt_value(value, spec: str | None) -> str:
    if isinstance(value, list):
        return ", ".join(fmt_value(v, spec) for v in value)
    if spec is None:
        return str(value)
    return FORMATS[spec](value) if spec in FORMATS else format(value, spec)


def md(head: list[str], rows: list[list]) -> str:
    """A Markdown table."""
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(out)


TABLES: dict[str, Callable[[Sources], str]] = {}


def table(name: str):
    def register(fn):
        TABLES[name] = fn
        return fn
    return register


# ---- headline (README) --------------------------------------------------------------------------

@table("headline")
def headline(src: Sources) -> str:
    rec, pp = src.metrics("record_pursuit"), src.metrics("predict_pursuit")
    enc, pred = src.metrics("encode_obstacles"), src.metrics("predict_obstacles")
    obs = src.metrics("record_obstacles")
    saved = pp["supervisor"]["energy_saved_at_max_lost"]["abort rule (raw prefix)"]
    fam = enc["familiarity"]["test_vs_holdout"]
    best = max((s for s in BASELINES if s in fam), key=lambda s: fam[s]["auroc"])
    perf, tr = pred["performance"]["test"], pred["triage"]
    seeds = rec["captures_over_seeds"]
    rows = [
        ["pursuit: DDPG test captures, mean over 5 seeds: full / residual (on robust intercept)",
         f"{seeds['full']['mean']:,.0f} / {seeds['residual']['mean']:,.0f}",
         f"intercept {n(rec['captures']['intercept'])}, robust intercept {n(rec['captures']['robust_intercept'])}"
         f" (bound {n(rec['capturable'])})", "[pursuit](docs/results/pursuit.md)"],
        ["pursuit: P(capture) before the game, AUROC (trees on the conditions)",
         f3(pp["pre_game"]["gbm on conditions"]["auroc"]),
         f"historical binned rate {f3(pp['pre_game']['binned rate (conditions)']['auroc'])}",
         "[pursuit competency](docs/results/pursuit_competency.md)"],
        ["pursuit: distance saved by the abort rule, ≤ "
         f"{pct(pp['supervisor']['max_captures_lost'], 0)} of captures lost",
         pct(saved["distance_saved_share"]),
         f"oracle (capturable bound) {pct(pp['supervisor']['oracles']['oracle: capturable bound']['distance_saved_share'])}",
         "[pursuit competency](docs/results/pursuit_competency.md)"],
        ["obstacles: classifier accuracy, held-out train world / test world",
         f"{pct(obs['accuracy_by_split']['val'])} / {pct(obs['accuracy_by_split']['test'])}", DASH,
         "[obstacle world](docs/results/obstacle_world_and_encoder.md)"],
        ["obstacles: familiarity AUROC, test world vs holdout",
         f3(fam["familiarity"]["auroc"]), f"{best.replace('_', ' ')} {f3(fam[best]['auroc'])}",
         "[obstacle world](docs/results/obstacle_world_and_encoder.md)"],
        ["obstacles: failure prediction AUROC on the test world (competency)",
         f3(perf["competency"]["auroc"]), f"MSP {f3(perf['msp']['auroc'])}",
         "[predictors](docs/results/predictors_and_analyzer.md)"],
        ["obstacles: analyzer, accuracy on passed frames (in-distribution passed)",
         f"{pct(tr['competency']['passed_accuracy'])} ({pct(tr['competency']['in_distribution_passed_share'])})",
         f"MSP at equal coverage {pct(tr['msp_equal_coverage']['passed_accuracy'])}",
         "[predictors](docs/results/predictors_and_analyzer.md)"],
    ]
    return md(["result", "value", "compared with", "page"], rows)


# ---- pursuit.md ---------------------------------------------------------------------------------

POLICY_LABELS = {
    "bearing": "bearing-following, initial speed kept (the seed's Table 9)",
    "bearing_full_speed": "bearing-following at full speed",
    "pn": "proportional navigation",
    "intercept": "predicted-intercept-point guidance",
    "intercept_radius": "intercept guidance aimed with the capture radius",
    "robust_intercept": "robust intercept: the radius-aware aim hedged over the estimate's sigma points",
    "ddpg_full": "DDPG, full observation",
    "ddpg_no_covariance": "DDPG, no covariance (the same state without the covariance entries)",
    "ddpg_no_uncertainty": "DDPG, no uncertainty (the text's positions only)",
    "ddpg_residual": "DDPG residual (train.pursuit.residual.law + learned correction)",
}
def ordered(policies) -> list[str]:
    """The labelled policies first, in the labels' order, then any new one by name."""
    return [p for p in POLICY_LABELS if p in policies] + sorted(p for p in policies if p not in POLICY_LABELS)


def by_bin(items) -> list:
    """Bins like "0-200" by their lower edge; other keys (angle classes) as they come."""
    return sorted(items, key=lambda kv: float(kv[0].split("-")[0]) if kv[0][0].isdigit() else 0.0)


VARIANTS = ("full", "no_covariance", "no_uncertainty")      # required: committed before issue 23
OPTIONAL_VARIANTS = ("residual",)                             # metrics/train_pursuit_residual.json: after its rerun


@table("pursuit_policies")
def pursuit_policies(src: Sources) -> str:
    rec = src.metrics("record_pursuit")
    rows = [[POLICY_LABELS.get(p, p), n(rec["captures"][p]), pct(rec["capture_rate"][p]),
             pct(rec["share_of_bound"][p]), n(rec["wins_outside_bound"][p])] for p in ordered(rec["captures"])]
    return md(["policy", "captures", "capture rate", "share of bound", "wins outside the bound"], rows)


@table("pursuit_measured_range")
def pursuit_measured_range(src: Sources) -> str:
    rec = src.metrics("record_pursuit")
    old = rec["captures_with_measured_range_covariance"]
    return md(["law", "captures, consistent filter", "captures, R at the measured range"],
              [[POLICY_LABELS.get(p, p), n(rec["captures"][p]), n(old[p])] for p in ordered(old)])


@table("pursuit_training")
def pursuit_training(src: Sources) -> str:
    rows = []
    for variant in VARIANTS + OPTIONAL_VARIANTS:
        m = src.metrics(f"train_pursuit_{variant}", optional=variant in OPTIONAL_VARIANTS)
        if m is None:
            rows.append([variant] + [DASH] * 5)
            continue
        seeds = m.get("seeds")
        per_seed = DASH if seeds is None else ", ".join(
            f"{s}: {f3(r)}" for s, r in seeds["select_capture_rate"].items())
        mean = DASH if seeds is None else f3(seeds["select_capture_rate_mean"])
        rows.append([variant, n(m["steps"]), f"{f3(m['best_val_capture_rate'])} ({n(m['best_step'])})",
                     f3(m["final_val_capture_rate"]), f3(m["select_capture_rate"]), f"{per_seed} (mean {mean})"])
    return md(["variant", "steps", "best validation rate (step)", "final validation rate",
               "selection rate, named seed", "selection rate per seed"], rows)


def _paired_row(label: str, d: Mapping) -> list:
    return [label, n(d["games"]), n(d["wins_a"]), n(d["wins_b"]), n(d["only_a"]), n(d["only_b"]),
            pval(d["mcnemar_p"])]


@table("pursuit_paired")
def pursuit_paired(src: Sources) -> str:
    rec = src.metrics("record_pursuit")
    rows = [_paired_row("all: full vs no_uncertainty", rec["full_vs_no_uncertainty"]),
            _paired_row("all: full vs no_covariance", rec["full_vs_no_covariance"])]
    for condition, bins in rec["full_vs_no_covariance"]["by"].items():
        for key, d in by_bin(bins.items()):
            rows.append(_paired_row(f"{condition.replace('_', ' ')} {key}", d))
    return md(["games (full vs no_covariance unless named)", "games", "wins a", "wins b", "only a",
               "only b", "McNemar p"], rows)


@table("pursuit_levers")
def pursuit_levers(src: Sources) -> str:
    t = src.csv("plots/train_pursuit/levers.csv", ("lever", "changes", "base", "variant", "select_capture_rate",
                                                   "best_val_capture_rate", "best_step", "final_val_capture_rate",
                                                   "law_select_capture_rate"))
    rounds = list(dict.fromkeys(t["base"]))
    legend = "\n".join(f"* **{b.split(':')[0]}**:{b.partition(':')[2]}" for b in rounds)
    rows = [[r["base"].split(":")[0], r["lever"], r["variant"], f"`{r['changes']}`", f3(r["select_capture_rate"]),
             f"{f3(r['best_val_capture_rate'])} ({n(r['best_step'])})", f3(r["final_val_capture_rate"]),
             DASH if pd.isna(r["law_select_capture_rate"]) else f3(r["law_select_capture_rate"])]
            for _, r in t.iterrows()]
    return legend + "\n\n" + md(["round", "lever", "variant", "changes", "selection rate",
                                  "best validation (step)", "final validation", "the law's selection rate"], rows)


@table("pursuit_tracker")
def pursuit_tracker(src: Sources) -> str:
    tc = src.metrics("record_pursuit")["tracker_consistency"]
    rows = []
    for mode, d in tc.items():
        for step, s in sorted(d["steps"].items(), key=lambda kv: int(kv[0])):
            rows.append([mode, f"{step} s", n(s["games"]), f"{s['mean_nees']:.3f}",
                         f"[{s['band_low']:.3f}, {s['band_high']:.3f}]", "yes" if s["inside"] else "**no**"])
        rows.append([mode, "all steps", DASH, f"{d['mean_nees']:.3f}", DASH, DASH])
    return md(["pursuer", "at", "games", "mean NEES", "95 % band", "inside"], rows)


@table("pursuit_seeds")
def pursuit_seeds(src: Sources) -> str:
    return seeds_tables(src.metrics("record_pursuit"))


@table("pursuit_seeds_before_robust_law")
def pursuit_seeds_before_robust_law(src: Sources) -> str:
    return seeds_tables(src.json_file("plots/checks/record_pursuit_before_robust_law.json"))


@table("pursuit_seeds_first_machine")
def pursuit_seeds_first_machine(src: Sources) -> str:
    return seeds_tables(src.json_file("plots/checks/record_pursuit_first_machine.json"))


def seeds_tables(rec: Node) -> str:
    """The captures over seeds and their paired differences, from record_pursuit's figures."""
    over = rec.get("captures_over_seeds")                     # optional: absent before issue 23's rerun
    if over is None:
        return md(["variant", "captures per seed", "mean [95 % interval]", "seeds above each law"],
                  [[DASH, DASH, DASH, DASH]])
    rows = [[v, ", ".join(f"{s}: {n(c)}" for s, c in d["per_seed"].items()), ci(d, lambda x: f"{x:,.1f}"),
             ", ".join(f"{b} {k}" for b, k in d["seeds_above"].items()) or DASH] for v, d in over.items()]
    out = md(["variant", "captures per seed", "mean [95 % interval]", "seeds above each law"], rows)
    diffs = rec.get("captures_over_seeds_differences", {})
    drows = [[k.replace("_minus_", " − "), ci(d, lambda x: f"{x:+,.1f}"), pct(d["share_of_draws_above_0"])]
             for k, d in diffs.items()]
    return out + "\n\n" + md(["paired difference", "captures [95 % interval]", "draws above 0"],
                             drows or [[DASH, DASH, DASH]])


@table("pursuit_information")
def pursuit_information(src: Sources) -> str:
    """scripts/pursuit_information.py: the laws on the estimate and on the true state."""
    t = src.csv("plots/checks/pursuit_information.csv")
    rows = [[r.set, r.law, r.observation, n(r.games), f"{r.capture_share:.4f}",
             ci({"mean": r.minus_intercept_estimate, "ci_low": r.ci_low, "ci_high": r.ci_high}, lambda x: f"{x:+.4f}"),
             f"{r.capturable_share:.4f}"] for r in t.itertuples()]
    return md(["set", "law", "observes", "games", "capture share", "minus the law on the estimate [95 %]",
               "capturable"], rows)


# ---- introspection.md ---------------------------------------------------------------------------

@table("cluster_pursuit_strategies")
def cluster_pursuit_strategies(src: Sources) -> str:
    s = src.metrics("cluster_pursuit")["strategies"]
    rows = [[k, d["label"], n(d["games"]), pct(d["share_win"]), pct(d["share_max_dist_loss"]),
             pct(d["share_timeout_loss"]), f"{d['mean_initial_distance']:.0f} m", f"{d['mean_target_speed']:.2f} m/s",
             pct(d["behind_share"]), f"{d['median_commitment']:.0f}"] for k, d in s.items()]
    return md(["strategy", "label", "games", "wins", "separation losses", "time-outs", "mean initial distance",
               "mean target speed", "from behind", "median commitment"], rows)


@table("separability")
def separability(src: Sources) -> str:
    s = src.metrics("cluster_pursuit")["separability"]
    names = {"inputs": "inputs (the actor's own features)", "behaviours": "behaviours (activations)",
             "actions": "actions"}
    rows = [[names[k], f3(s[k]["knn_accuracy"]), f2(s[k]["silhouette"])] for k in names]
    rows.append(["majority share", f3(s["behaviours"]["majority_share"]), ""])
    return md(["embedding (2-D UMAP)", "k-NN outcome accuracy", "silhouette"], rows)


@table("inputs_vs_behaviours")
def inputs_vs_behaviours(src: Sources) -> str:
    iv = src.metrics("cluster_pursuit")["inputs_vs_behaviours"]
    lp, oc = iv["linear_probe"], iv["outcome_classifier"]
    layers = ", ".join(f"{k} {f2(v)}" for k, v in lp["r2_by_layer"].items())
    rows = [["ridge probe: activations from inputs, R² (by layer)", f"{f2(lp['r2'])} ({layers})",
             f"{n(lp['folds'])} folds by game, {n(lp['items'])} games, {n(lp['rows'])} decisions"],
            ["logistic outcome classifier on the inputs", f3(oc["accuracy_inputs"]), f"majority {f3(oc['majority_share'])}"],
            ["… with the activations added", f3(oc["accuracy_inputs_and_activations"]),
             f"gain {oc['gain']:+.3f} ± {oc['gain_fold_std']:.3f} over {n(oc['folds'])} folds"],
            ["strategies on inputs vs on behaviours, ARI", f2(iv["strategy_ari_inputs_vs_behaviours"]), ""]]
    return md(["control", "value", "detail"], rows)


COMPARISONS = {"win_gt_max_dist_loss": "wins > separation losses", "win_gt_timeout_loss": "wins > time-outs"}


def _mw(d: Mapping) -> list:
    return [f"{n(d['n_a'])} / {n(d['n_b'])}", f2(d["prob_superiority"]), pval(d["p_value"])]


@table("commitment_tests")
def commitment_tests(src: Sources) -> str:
    c = src.metrics("cluster_pursuit")["commitment"]
    rows = []
    for key, label in COMPARISONS.items():
        rows.append([label, "commitment (Eq. 13)"] + _mw(c["mann_whitney"][key]))
        rows.append([label, "length-normalised"] + _mw(c["length_normalised"]["mann_whitney"][key]))
    return md(["comparison", "measure", "games", "prob. of superiority", "Mann–Whitney p"], rows)


@table("commitment_strata")
def commitment_strata(src: Sources) -> str:
    lc = src.metrics("cluster_pursuit")["commitment"]["length_controlled"]
    rows = []
    for key, label in COMPARISONS.items():
        raw, norm = lc["commitment"][key]["strata"], lc["normalised_commitment"][key]["strata"]
        for stratum in sorted(raw, key=lambda s: int(s.split("-")[0])):
            r, q = raw[stratum], norm[stratum]
            rows.append([label, f"{stratum} steps", f"{n(r['n_a'])} / {n(r['n_b'])}", f2(r["prob_superiority"]),
                         pval(r["p_value"]), f2(q["prob_superiority"]), pval(q["p_value"])])
        reg, qreg = lc["commitment"][key]["regression_on_log_length"], lc["normalised_commitment"][key][
            "regression_on_log_length"]
        rows.append([label, "OLS on log length: group coefficient p", n(reg["n"]), DASH, pval(reg["p_group"]),
                     DASH, pval(qreg["p_group"])])
    return md(["comparison", "game length", "games", "prob. of superiority", "p", "normalised: prob. of sup.",
               "normalised: p"], rows)


# ---- obstacle_world_and_encoder.md --------------------------------------------------------------

@table("obstacle_accuracy")
def obstacle_accuracy(src: Sources) -> str:
    r = src.metrics("record_obstacles")
    names = {"fit": "fit (the classifier's training frames)", "val": "held-out train-world paths",
             "test": "test world", "shift": "validation-shift world", "fault": "sensor-fault episodes"}
    acc = r["accuracy_by_split"]
    return md(["frames", "classifier accuracy"],
              [[names.get(k, k), pct(acc[k])] for k in [*[k for k in names if k in acc], *[k for k in acc if k not in names]]])


@table("obstacle_roles")
def obstacle_roles(src: Sources) -> str:
    roles = src.metrics("record_obstacles")["roles"]
    order = ("fit", "calibrate", "holdout", "shift", "test", "fault_calibrate", "fault_holdout", "fault_test")
    keys = [k for k in order if k in roles] + [k for k in roles if k not in order]
    return md(["role", "paths", "frames"], [[f"`{k}`", n(roles[k]["paths"]), n(roles[k]["frames"])] for k in keys])


@table("encoder_summary")
def encoder_summary(src: Sources) -> str:
    e = src.metrics("encode_obstacles")
    rows = [["topics kept", n(e["topics"])], ["vocabulary (words)", n(e["vocabulary"])],
            ["held-out perplexity (calibrate)", f"{e['held_out_perplexity']:.1f}"],
            ["bank row per experience", f"{e['bytes_per_experience']:.0f} bytes"],
            ["PNG frame over bank row", f"{e['compression_png_over_stored']:.0f}×"],
            ["frame-to-frame KL over across-property KL", f2(e["stability"]["consecutive_over_across"])],
            ["property from topics, accuracy (chance)",
             f"{pct(e['property_from_topics']['accuracy'])} ({pct(e['property_from_topics']['chance'], 0)})"],
            ["experiences in the memory bank", n(e["bank_experiences"])]]
    return md(["encoder", "value"], rows)


BASELINES = ("image_stats_probe", "msp", "energy", "max_logit", "react", "ash", "vim", "knn", "mahalanobis",
             "parce", "similar_count", "neg_kth_kl")
FRAME_TASKS = ("test_vs_holdout", "test_other_ground_vs_holdout", "test_own_ground_vs_holdout", "fault_vs_holdout",
               "fault_black_vs_holdout", "fault_ground_vs_holdout", "fault_sky_vs_holdout", "fault_tilted_vs_holdout",
               "fault_smeared_vs_holdout", "fault_vs_test")


@table("familiarity_frames")
def familiarity_frames(src: Sources) -> str:
    """AUROC per task and score; bold: the best, ours if it beats every baseline."""
    fam = src.metrics("encode_obstacles")["familiarity"]
    scores = ("familiarity",) + BASELINES
    rows = []
    for t in FRAME_TASKS:
        d = fam[t]
        best = max(d[s]["auroc"] for s in BASELINES if s in d)
        ours = d["familiarity"]["auroc"]
        cells = []
        for s in scores:
            if s not in d:
                cells.append(DASH)
                continue
            v = d[s]["auroc"]
            bold = (s == "familiarity" and v > best) or (s != "familiarity" and v == best and ours <= best)
            cells.append(f"**{f3(v)}**" if bold else f3(v))
        rows.append([f"{t} ({n(d['familiarity']['n_in'])} / {n(d['familiarity']['n_out'])})"] + cells)
    return md(["task (frames in / out)"] + [s.replace("_", " ") for s in scores], rows)


@table("familiarity_paired")
def familiarity_paired(src: Sources) -> str:
    """Ours minus each baseline, AUROC, with the paired path-bootstrap 95 % interval."""
    paired = src.metrics("encode_obstacles")["familiarity_paired"]
    tasks = [t for t in ("test_vs_holdout", "test_own_ground_vs_holdout", "fault_vs_holdout") if t in paired]
    names = [b for b in BASELINES if any(b in paired[t] for t in tasks)]
    return md(["ours minus"] + tasks, [[b.replace("_", " ")] + [ci(paired[t].get(b, {})) for t in tasks]
                                       for b in names])


@table("familiarity_properties")
def familiarity_properties(src: Sources) -> str:
    fam = src.metrics("encode_obstacles")["familiarity"]
    rows = []
    for t in sorted(k for k in fam if k.startswith("test_") and "_vs_holdout_" in k):
        d = fam[t]
        others = {s: d[s]["auroc"] for s in BASELINES if s in d and s != "image_stats_probe"}
        best = max(others, key=others.get)
        rows.append([t.split("_vs_")[0][5:], f3(d["familiarity"]["auroc"]), f3(d["image_stats_probe"]["auroc"]),
                     f"{f3(others[best])} ({best})"])
    return md(["test-world property", "familiarity", "image-statistics probe", "best other baseline"], rows)


@table("familiarity_regions")
def familiarity_regions(src: Sources) -> str:
    fm = src.metrics("encode_obstacles")["familiarity_model"]
    objective = fm.get("regions_objective", {})
    rows = [[k + (" (one pooled reference)" if k == "1" else ""), f3(v),
             "**chosen**" if int(k) == fm.get("reference_regions", 1) else ""]
            for k, v in sorted(objective.items(), key=lambda kv: int(kv[0]))]
    return md(["reference regions", "choose objective (cross-fitted, its channels)", ""], rows)


WINDOW_TASKS = ("test_vs_holdout", "test_other_ground_vs_holdout", "test_own_ground_vs_holdout", "fault_vs_holdout")


def window_sizes(win) -> list[str]:
    """The window report's ``n<N>`` keys, shortest window first."""
    return sorted((k for k in win if re.fullmatch(r"n\d+", k)), key=lambda k: int(k[1:]))


@table("familiarity_window")
def familiarity_window(src: Sources) -> str:
    win = src.metrics("encode_obstacles")["familiarity_window"]
    rows = [[key[1:]] + [f"{f3(win[key][t]['mean'])} / {f3(win[key][t]['ks'])}" if t in win[key] else DASH
                         for t in WINDOW_TASKS]
            for key in window_sizes(win)]
    out = md(["first N frames of a path"] + [f"{t} (mean / KS)" for t in WINDOW_TASKS], rows)
    chosen = win.get("aggregate", {"chosen": "mean"})
    if chosen.get("choose_auroc"):
        out += (f"\n\nChosen on the choose roles (calibrate paths' first {chosen['frames']} frames against the "
                "shift world's and the calibrate fault episodes', mean AUROC): "
                + ", ".join(f"{a} {f3(v)}" for a, v in chosen["choose_auroc"].items())
                + f" → **{chosen['chosen']}**, the headline and the stream's verdict.")
    by = win.get("detection_by_aggregate", {win["detection"].get("aggregate", "mean"): win["detection"]})
    det = win["detection"]
    drows = [[agg, name, n(d["paths"]), n(d["median_frames_to_detection"]), pct(d["detected_share"]),
              pct(d["false_alarm_share_check"])]
             for agg, dd in by.items()
             for name in ("test", "test_other_ground", "test_own_ground", "fault_holdout") if name in dd
             for d in [dd[name]]]
    return (out + f"\n\nDetection over a running window of {det['window']} frames (the stream's), threshold at "
            f"{pct(det['false_alarm'], 0)} of calibrate paths ever alarming:\n\n"
            + md(["window aggregate", "paths of", "paths", "median frames to detection", "detected",
                  "holdout paths that alarm"], drows))


@table("familiarity_window_baselines")
def familiarity_window_baselines(src: Sources) -> str:
    win = src.metrics("encode_obstacles")["familiarity_window"]
    rows = [[key[1:]] + [f"{f3(win[key][t]['ks_softmax'])} / {f3(win[key][t]['mmd_topics'])} / {f3(win[key][t]['auroc'])}"
                         if "ks_softmax" in win[key].get(t, {}) else DASH for t in WINDOW_TASKS]
            for key in window_sizes(win)]
    return md(["first N frames of a path"] + [f"{t} (KS softmax / MMD topics / ours)" for t in WINDOW_TASKS], rows)


@table("unseen_shifts")
def unseen_shifts(src: Sources) -> str:
    t = src.csv("plots/checks/unseen_shifts.csv", ("world", "differs_by", "frames", "accuracy",
                                                              "holdout_accuracy", "unfamiliar_share",
                                                              "auroc_familiarity", "auroc_msp", "continue_share"))
    rows = [[r["world"], r["differs_by"], n(r["frames"]), pct(r["accuracy"]),
             pct(r["unfamiliar_share"]), f3(r["auroc_familiarity"]), f3(r["auroc_msp"]),
             ci({"mean": r["familiarity_minus_msp"], "ci_low": r["ci_low"], "ci_high": r["ci_high"]}),
             pct(r["window10_unfamiliar_paths"]), pct(r["continue_share"]),
             pct(r["accuracy_on_continue"])] for _, r in t.iterrows()]
    ref = t.iloc[0]
    return (md(["world", "differs from the train world by", "frames", "classifier accuracy", "flagged unfamiliar",
                "familiarity AUROC", "MSP AUROC", "familiarity − MSP", "paths whose window alarms",
                "analyzer continues", "accuracy when it continues"], rows)
            + f"\n\nHeld-out train-world frames (the reference): accuracy {pct(ref['holdout_accuracy'])}, "
              f"flagged unfamiliar {pct(ref['holdout_unfamiliar_share'])}, paths whose window alarms "
              f"{pct(ref['holdout_window10_unfamiliar_paths'])}.")


@table("unseen_shifts_adaptation")
def unseen_shifts_adaptation(src: Sources) -> str:
    t = src.csv("plots/checks/unseen_shifts.csv", ("world", "adapt_ingested_frames", "adapt_other_frames",
                                                              "adapt_familiar_before", "adapt_familiar_after",
                                                              "adapt_with_history_after", "adapt_continue_before",
                                                              "adapt_continue_after"))
    t = t[t["adapt_ingested_frames"].notna()]
    gain = "adapt_gate_accuracy_gain"
    rows = [[r["world"], n(r["adapt_ingested_frames"]), n(r["adapt_other_frames"]),
             f"{pct(r['adapt_familiar_before'])} → {pct(r['adapt_familiar_after'])}",
             pct(r["adapt_with_history_after"]),
             f"{pct(r['adapt_continue_before'])} → {pct(r['adapt_continue_after'])}",
             f"{pct(r['adapt_accuracy_on_continue_before'])} → {pct(r['adapt_accuracy_on_continue_after'])}",
             f"{pct(r['adapt_continue_after_no_gate'])}, {pct(r['adapt_accuracy_on_continue_after_no_gate'])}",
             ci({"mean": r[gain], "ci_low": r[f"{gain}_ci_low"], "ci_high": r[f"{gain}_ci_high"]},
                lambda v: f"{100 * v:+.1f}") + " points" * (not missing(r[gain]))]
            for _, r in t.iterrows()]
    return md(["world", "frames ingested", "other frames", "familiar", "with a historical accuracy after",
               "analyzer continues", "accuracy when it continues", "after, without the ingested-outcome gate",
               "the gate's accuracy gain on passed frames (95 %, paths)"], rows)


@table("unseen_shifts_failure")
def unseen_shifts_failure(src: Sources) -> str:
    t = src.csv("plots/checks/unseen_shifts.csv", ("world", "frames", "accuracy", "errors",
                                                              "failure_auroc_competency", "failure_auroc_msp",
                                                              "failure_competency_minus_msp", "failure_ci_low",
                                                              "failure_ci_high", "ece_expected_accuracy",
                                                              "mean_expected_accuracy"))
    t = t[t["accuracy"].notna()]
    rows = [[r["world"], n(r["frames"]), n(r["errors"]), pct(r["accuracy"]), pct(r["mean_expected_accuracy"]),
             f3(r["failure_auroc_competency"]), f3(r["failure_auroc_msp"]),
             ci({"mean": r["failure_competency_minus_msp"], "ci_low": r["failure_ci_low"],
                 "ci_high": r["failure_ci_high"]}),
             f3(r["ece_expected_accuracy"])] for _, r in t.iterrows()]
    return md(["world", "frames", "classifier errors", "classifier accuracy", "mean expected accuracy",
               "failure AUROC (competency)", "failure AUROC (MSP)", "competency − MSP", "ECE"], rows)


@table("familiarity_ablation")
def familiarity_ablation(src: Sources) -> str:
    t = src.csv("plots/encode_obstacles/novelty_ablation.csv", ("variant", "channels"))
    cols = [c for c in t.columns if c.endswith("_vs_calibrate") or c.endswith("_vs_holdout")]
    return md(["variant", "channels"] + cols, [[r["variant"], r["channels"]] + [f3(r[c]) for c in cols]
                                               for _, r in t.iterrows()])


TEXTURE_TRIAL = "plots/checks/texture_channels_trial"


@table("texture_channels_trial")
def texture_channels_trial(src: Sources) -> str:
    """The default run beside one whose novelty candidates also held colour_pairs and colour_texture:
    what the choose roles picked from them, and what the report roles then showed."""
    if src.json_file(f"{TEXTURE_TRIAL}/record_obstacles.json").data != src.metrics("record_obstacles").data:
        raise ReportError(f"{TEXTURE_TRIAL}/: recorded from another classifier run than metrics/: rerun it "
                          "(its README.md says how)")
    runs = [src.metrics("encode_obstacles"), src.json_file(f"{TEXTURE_TRIAL}/encode_obstacles.json")]
    triage = [src.metrics("predict_obstacles")["triage"], src.json_file(f"{TEXTURE_TRIAL}/predict_obstacles.json")["triage"]]
    rows = [["chosen", *("+".join(r["familiarity_model"]["channels"]) + f", {r['familiarity_model']['reference_regions']} "
                         "regions" for r in runs)]]
    for task in ("shift_objects_vs_calibrate", "shift_condition_vs_calibrate", "fault_vs_calibrate"):
        rows.append([f"choose: {task}", *(f3(r["familiarity_choose"][task]["familiarity"]["auroc"]) for r in runs)])
    for task in ("test_vs_holdout", "test_own_ground_vs_holdout", "test_other_ground_vs_holdout", "fault_vs_holdout",
                 "fault_tilted_vs_holdout"):
        rows.append([f"report: {task}", *(f3(r["familiarity"][task]["familiarity"]["auroc"]) for r in runs)])
    rows.append(["report: test_vs_holdout, 10-frame window",
                 *(f3(r["familiarity_window"]["n10"]["test_vs_holdout"]["auroc"]) for r in runs)])
    rows.append(["triage: accuracy on passed frames", *(pct(t["competency"]["passed_accuracy"]) for t in triage)])
    rows.append(["triage: in-distribution frames passed", *(pct(t["competency"]["in_distribution_passed_share"])
                                                            for t in triage)])
    return md(["", "default candidates", "with colour_pairs and colour_texture"], rows)


@table("image_stats_components")
def image_stats_components(src: Sources) -> str:
    t = src.csv("plots/choices/image_stats_components.csv", ("components",))
    cols = [c for c in t.columns if c != "components"]
    return md(["components"] + cols, [[f"{int(r['components'])}"] + [f3(r[c]) for c in cols] for _, r in t.iterrows()])


@table("sparse_floor")
def sparse_floor(src: Sources) -> str:
    t = src.csv("plots/benchmarks/sparse_floor_cost.csv", ("sparse_floor",))
    cols = [c for c in t.columns if c != "sparse_floor"]
    return md(["sparse_floor"] + cols, [[f"{r['sparse_floor']:g}"] + [f3(r[c]) for c in cols] for _, r in t.iterrows()])


@table("similarity_scale")
def similarity_scale(src: Sources) -> str:
    t = src.csv("plots/benchmarks/similarity_scale.csv", ("size", "method", "queries", "ms_mean", "speedup_vs_dense"))
    t = t[t["method"] != "answers_all_frames"]
    rows = [[n(r["size"]), r["method"], n(r["queries"]), f2(r["ms_mean"]), f"{r['speedup_vs_dense']:.2f}×",
             DASH if pd.isna(r.get("recall_at_50")) else f2(r["recall_at_50"])] for _, r in t.iterrows()]
    return md(["stored", "search", "queries", "ms per query (mean)", "speed-up over dense", "recall@50"], rows)


@table("failure_signals")
def failure_signals(src: Sources) -> str:
    t = src.csv("plots/choices/failure_signals.csv", ("role", "signal", "frames", "errors", "deployed_accuracy",
                                                      "member_accuracy", "auroc", "minus_msp", "ci_low", "ci_high"))
    rows = [[r["role"], r["signal"], n(r["frames"]), n(r["errors"]), f3(r["deployed_accuracy"]),
             f3(r["member_accuracy"]), f3(r["auroc"]),
             DASH if r["signal"] == "msp" else ci({"mean": r["minus_msp"], "ci_low": r["ci_low"],
                                                   "ci_high": r["ci_high"]})]
            for _, r in t.iterrows()]
    return md(["role", "signal", "frames", "errors", "deployed accuracy", "member accuracy", "failure AUROC",
               "minus msp [95 %]"], rows)


@table("failure_ceiling")
def failure_ceiling(src: Sources) -> str:
    t = src.csv("plots/checks/failure_ceiling.csv", ("score", "frames", "errors", "auroc", "minus_msp", "ci_low",
                                                    "ci_high"))
    msp, committed = t.loc[t["score"] == "msp", "auroc"], src.metrics("predict_obstacles")["performance"]["test"]["msp"]["auroc"]
    if len(msp) != 1 or round(float(msp.iloc[0]), 4) != round(float(committed), 4):
        raise ReportError(f"plots/checks/failure_ceiling.csv: its msp AUROC is not the metrics' {committed}: rerun "
                          "`python -m scripts.failure_ceiling`")
    rows = [[r["score"], f3(r["auroc"]), DASH if r["score"] == "msp" else
             ci({"mean": r["minus_msp"], "ci_low": r["ci_low"], "ci_high": r["ci_high"]})] for _, r in t.iterrows()]
    return md(["test world, right vs wrong, by", "failure AUROC", "minus msp [95 %]"], rows)


@table("failure_ceiling_properties")
def failure_ceiling_properties(src: Sources) -> str:
    t = src.csv("plots/checks/failure_ceiling_properties.csv", ("property", "holdout", "shift", "test"))
    return md(["property", "holdout", "shift world", "test world"],
              [[r["property"], pct(r["holdout"]), pct(r["shift"]), pct(r["test"])] for _, r in t.iterrows()])


@table("online_latency")
def online_latency(src: Sources) -> str:
    t = src.csv("plots/benchmarks/online_latency.csv", ("component", "label", "stored", "p50_ms", "p99_ms"))
    sizes = sorted(t["stored"].unique())
    rows = [[label] + [f"{f2(g[g['stored'] == s]['p50_ms'].iloc[0])} / {f2(g[g['stored'] == s]['p99_ms'].iloc[0])}"
                       for s in sizes]
            for label, g in t.groupby("label", sort=False)]
    return md(["component (ms per frame, p50 / p99)"] + [f"{n(s)} stored" for s in sizes], rows)


@table("online_throughput")
def online_throughput(src: Sources) -> str:
    t = src.csv("plots/benchmarks/online_throughput.csv", ("workers", "max_batch", "stored", "load", "clients",
                                                           "rate", "requests_per_s", "errors", "p50_ms", "p99_ms",
                                                           "server_cpu_ms_per_request", "client_cores"))
    rows = [[int(r["workers"]), int(r["max_batch"]), n(r["stored"]),
             f"closed, {int(r['clients'])} clients" if r["load"] == "closed" else f"open, {r['rate']:.0f} req/s",
             f"{r['requests_per_s']:.1f}", int(r["errors"]), f"{r['p50_ms']:.0f}", f"{r['p99_ms']:.0f}",
             f"{r['server_cpu_ms_per_request']:.1f}", f2(r["client_cores"])]
            for _, r in t.iterrows()]
    return md(["workers", "max batch", "stored", "load", "requests/s", "errors", "p50 ms", "p99 ms",
               "server CPU ms / request", "load generator (cores)"], rows)


# Targets are the issues' stated goals (constants, not results); the measured side is read.
FAMILIARITY_TARGETS = (("test world vs holdout, per frame", ("familiarity", "test_vs_holdout"), 0.90),
                       ("train-world faults vs holdout, per frame", ("familiarity", "fault_vs_holdout"), 0.99),
                       ("test world vs holdout, first 10 frames (chosen aggregate)", ("familiarity_window", "n10"), 0.99))
FAULT_MODE_TARGET = 0.95                    # issue 20: every fault mode, per frame


@table("familiarity_targets")
def familiarity_targets(src: Sources) -> str:
    e = src.metrics("encode_obstacles")
    iv = src.csv("plots/checks/familiarity_intervals.csv", ("task", "over", "frames", "ci_low", "ci_high"))

    def interval(task: str, frames: int | None, auroc: float) -> str:
        r = iv[(iv["task"] == task) & (iv["over"] == ("frame" if frames is None else "window"))]
        r = r[r["frames"].isna()] if frames is None else r[r["frames"] == frames]
        if not len(r):
            return DASH
        if round(float(r["auroc"].iloc[0]), 4) != round(float(auroc), 4):
            raise ReportError(f"plots/checks/familiarity_intervals.csv: {task} is {r['auroc'].iloc[0]} there and "
                              f"{auroc} in the metrics: rerun `python -m scripts.familiarity_intervals`")
        return f"[{r['ci_low'].iloc[0]:.3f}, {r['ci_high'].iloc[0]:.3f}]"

    rows = []
    for label, (section, key), target in FAMILIARITY_TARGETS:
        if section == "familiarity":
            v = e[section][key]["familiarity"]["auroc"]
            where = interval(key, None, v)
        else:
            v = e[section][key]["test_vs_holdout"]["auroc"]
            where = interval("test_vs_holdout", int(key[1:]), v)
        rows.append([label, f3(v), where, f"≥ {target:.2f}", "met" if v >= target else "missed"])
    modes = {k[len("fault_"):-len("_vs_holdout")]: d["familiarity"]["auroc"] for k, d in e["familiarity"].items()
             if re.fullmatch(r"fault_[a-z]+_vs_holdout", k)}
    if modes:
        worst = min(modes, key=modes.get)
        rows.append([f"each fault mode vs holdout, per frame (the worst: {worst})", f3(modes[worst]),
                     interval(f"fault_{worst}_vs_holdout", None, modes[worst]), f"≥ {FAULT_MODE_TARGET:.2f}",
                     "met" if modes[worst] >= FAULT_MODE_TARGET else "missed"])
    return md(["AUROC", "measured", "95 % over paths", "target", ""], rows)


@table("familiarity_window_intervals")
def familiarity_window_intervals(src: Sources) -> str:
    iv = src.csv("plots/checks/familiarity_intervals.csv", ("task", "over", "frames", "auroc", "ci_low", "ci_high",
                                                            "paths_in", "paths_out"))
    w = iv[iv["over"] == "window"].sort_values(["task", "frames"], kind="stable")
    rows = [[r.task, n(r.frames), f3(r.auroc), f"[{r.ci_low:.3f}, {r.ci_high:.3f}]", f"{n(r.paths_in)} / {n(r.paths_out)}"]
            for r in w.itertuples()]
    return md(["task (vs holdout paths)", "first N frames", "AUROC", "95 % over paths", "paths in / out"], rows)


# ---- predictors_and_analyzer.md -----------------------------------------------------------------

@table("cluster_obstacles_strategies")
def cluster_obstacles_strategies(src: Sources) -> str:
    s = src.metrics("cluster_obstacles")["strategies"]
    return md(["strategy", "label", "fit frames", "fit accuracy", "held-out accuracy", "test-world share"],
              [[k, d["label"], n(d["fit_frames"]), pct(d["fit_accuracy"]), pct(d["val_accuracy"]),
                pct(d["test_share"])] for k, d in s.items()])


@table("strategy_predictor")
def strategy_predictor(src: Sources) -> str:
    st = src.metrics("predict_obstacles")["strategy"]
    cand = [[k, pct(st["calibrate_accuracy"][k]), pct(v)] for k, v in st["holdout_accuracy_by_candidate"].items()]
    out = md(["candidate (features.model)", "calibrate accuracy", "holdout accuracy"], cand)
    sets = [[name, n(st[name]["frames"]), pct(st[name]["accuracy"]), pct(st[name]["majority_share"]),
             pct(st[name]["merged_accuracy"]),
             pct(st["p_blocked_only_accuracy"][name]) if name in st["p_blocked_only_accuracy"] else DASH]
            for name in ("holdout", "test", "fault")]
    return out + "\n\n" + md(["frames", "n", "accuracy (chosen)", "majority share",
                              f"merged into {n(st['merge_groups'])} groups", "p(blocked) alone"], sets)


@table("strategy_sensitivity")
def strategy_sensitivity(src: Sources) -> str:
    t = src.csv("plots/predict_obstacles/strategy_sensitivity_k.csv", ("k", "holdout_accuracy", "majority_share"))
    return md(["k", "holdout accuracy", "majority share"],
              [[n(r["k"]), pct(r["holdout_accuracy"]), pct(r["majority_share"])] for _, r in t.iterrows()])


FAILURE_SCORES = ("competency", "competency_text", "competency_similarity", "competency_topics_only", "msp",
                  "confidnet", "trust_score", "knn_familiarity", "familiarity")


@table("failure")
def failure(src: Sources) -> str:
    """Failure prediction per score: AUROC / AURC / AUGRC on the raw score, ECE on the calibrated one."""
    perf = src.metrics("predict_obstacles")["performance"]
    sets = ("holdout", "test")
    head = [f"{s} ({n(perf[s]['_frames']['n'])}, {n(perf[s]['_frames']['errors'])} errors)" for s in sets]
    rows = []
    for name in FAILURE_SCORES:
        cells = []
        for s in sets:
            d = perf[s][name]
            cells.append(f"{f3(d['auroc'])} / {f3(d['aurc'])} / {f3(d['augrc'])} / {f3(d.get('ece'))}")
        rows.append([name.replace("_", " ")] + cells)
    out = md(["score"] + head, rows)
    diffs = [[other.replace("_", " ")] + [ci(perf[s][f"competency_minus_{other}"]) for s in sets]
             + [ci(perf[s][f"competency_minus_{other}_aurc"]) for s in sets]
             for other in ("msp", "competency_text", "confidnet")]
    return out + "\n\n" + md(["competency minus"] + [f"{s} AUROC" for s in sets] + [f"{s} AURC" for s in sets], diffs)


@table("performance_choice")
def performance_choice(src: Sources) -> str:
    perf = src.metrics("predict_obstacles")["performance"]
    chosen = f"{perf['source']}.{perf['features']}.{perf['model']}"
    rows = []
    for key, auroc in sorted(perf["choose_auroc"].items(), key=lambda kv: -kv[1]):
        source, features, model = key.split(".")
        rows.append([source, features, model, f"**{f3(auroc)}**" if key == chosen else f3(auroc)])
    return md(["frames learned from", "features", "model", f"AUROC on {' + '.join(perf['choose_roles'])}"], rows)


def calibration_rule(name: str) -> str:
    """A calibration rule's name in words (stages.predict.calibration.rule_names)."""
    if name.startswith("familiarity_tiers_"):
        return f"one map per familiarity verdict and tier ({name.rsplit('_', 1)[1]} tiers)"
    return {"pooled": "one map", "familiarity": "one map per familiarity verdict",
            "familiarity_logistic": "one logistic map of the score and the familiarity score"}[name]


@table("calibration")
def calibration(src: Sources) -> str:
    """The deployed map's ECE beside the maps that differ from it in one thing each."""
    perf = src.metrics("predict_obstacles")["performance"]
    roles = " + ".join(perf["calibration_roles"])
    by = perf.get("calibration_by", "pooled")
    rule = calibration_rule(by)
    head, keys = ["frames", f"ECE, {rule}, fitted on calibrate alone"], ["ece_calibrate_only_map"]
    if by.startswith("familiarity_tiers"):
        head, keys = head + [f"ECE, one map per familiarity verdict, fitted on {roles}"], keys + ["ece_verdict_map"]
    if by == "familiarity_logistic":
        head, keys = (head + [f"ECE, one logistic map of the score alone, fitted on {roles}"],
                      keys + ["ece_score_only_logistic_map"])
    if by != "pooled":
        head, keys = head + [f"ECE, one map, fitted on {roles}"], keys + ["ece_pooled_map"]
    head += [f"ECE, deployed: {rule}, fitted on {roles}"]
    return md(head, [[s] + [f3(perf[s]["competency"][k]) for k in keys + ["ece"]] for s in ("holdout", "test")])


@table("calibration_difference")
def calibration_difference(src: Sources) -> str:
    perf = src.metrics("predict_obstacles")["performance"]
    rule = calibration_rule(perf.get("calibration_by", "pooled"))
    cols = [(k, f"ECE, {rule} minus {o} [95 % CI]")
            for k, o in (("competency_minus_pooled_map_ece", "one map"),
                         ("competency_minus_verdict_map_ece", "one map per familiarity verdict"),
                         ("competency_minus_score_only_logistic_map_ece", "one logistic map of the score alone"))
            if any(k in perf[s] for s in ("holdout", "test"))]
    rows = [[s] + [ci(perf[s][k]) if k in perf[s] else DASH for k, _ in cols] for s in ("holdout", "test")]
    return md(["frames"] + [c for _, c in cols], rows)


@table("calibration_choice")
def calibration_choice(src: Sources) -> str:
    """The held-out ECE of each calibration rule on the calibration roles (path CV, and where the
    choice was by transfer each role under the map of the others), and the classifier's accuracy
    there by familiarity verdict."""
    perf = src.metrics("predict_obstacles")["performance"]
    cv = perf.get("calibration_cv") or {}
    roles = perf["calibration_roles"]
    rules = sorted((r for r in cv if r not in ("accuracy", "criterion")),
                   key=lambda r: (r != "pooled", r != "familiarity", r == "familiarity_logistic", r))
    transfer = all("transfer" in cv[r] for r in rules) and bool(rules)
    by_transfer = cv.get("criterion") == "transfer"
    rows = [[f"**{r}**" if r == perf.get("calibration_by") else r] + [f3(cv[r][x]) for x in roles] + [f3(cv[r]["mean"])]
            + ([f3(cv[r]["transfer"][x]) for x in roles] + [f3(cv[r]["transfer"]["mean"])] if transfer else [])
            for r in rules]
    rows += [[f"accuracy, {v} frames"] + [f3(cv["accuracy"][x][v]) for x in roles] + [DASH] * (1 + transfer * (len(roles) + 1))
             for v in ("familiar", "unfamiliar") if "accuracy" in cv]
    head = ["calibration map", *(f"{x} (path CV)" for x in roles),
            "mean (path CV)" + ("" if by_transfer else ": chooses")]
    if transfer:
        head += [*(f"{x} (map of the others)" for x in roles),
                 "mean (map of the others)" + (": chooses" if by_transfer else "")]
    return md(head, rows)


@table("performance_knn")
def performance_knn(src: Sources) -> str:
    """The default predictor beside the one the validation shift chooses with the deep-KNN feature
    among the candidates (plots/checks/performance_knn.json), on the report roles and online."""
    k = src.json_file("plots/checks/performance_knn.json")
    d = src.metrics("predict_obstacles")
    perf = d["performance"]

    def cells(report: dict, triage: dict) -> list[str]:
        return ([f"{f3(report[s]['competency']['auroc'])} / {f3(report[s]['competency']['ece'])}" for s in ("holdout", "test")]
                + [ci(report["test"]["minus_msp"]), f"{n(triage['passed'])} at {f3(triage['passed_accuracy'])}"])
    default = {s: {"competency": perf[s]["competency"], "minus_msp": perf[s]["competency_minus_msp"]}
               for s in ("holdout", "test")}
    svc = {(r["max_batch"], r["stored"], r["load"], r["clients"] or r["rate"]): r for r in k["service_2_workers"]}
    closed = svc[("16", "100000", "closed", "50.0")]
    t = src.csv("plots/benchmarks/online_throughput.csv", ("workers", "max_batch", "stored", "load", "clients",
                                                           "requests_per_s", "server_cpu_ms_per_request"))
    base = t[(t["workers"] == 2) & (t["max_batch"] == 16) & (t["stored"] == 100_000) & (t["load"] == "closed")
             & (t["clients"] == 50)].iloc[0]
    rows = [[f"default: {perf['features']}", ci(perf["choose_minus_text"])] + cells(default, d["triage"]["competency"])
            + [DASH, f"{base['requests_per_s']} req/s, {base['server_cpu_ms_per_request']} ms CPU"],
            [f"with deep KNN: {k['features_chosen']}", ci(k["choose_minus_text"])] + cells(k["report"], k["triage"])
            + [f"{n(k['parity_23400_frames']['decision_mismatches'])} decision, "
               f"{n(k['parity_23400_frames']['expected_accuracy_over_1e-6'])} expected accuracy "
               f"(max {f3(k['parity_23400_frames']['expected_accuracy_max_abs_diff'])})",
               f"{closed['requests_per_s']} req/s, {closed['server_cpu_ms_per_request']} ms CPU"]]
    return md(["predictor", "shift AUROC minus the text's [95 %]", "holdout AUROC / ECE", "test AUROC / ECE", "test minus msp [95 %]", "triage passed",
               "online vs offline, 23,400 frames", "service, 2 workers, 50 clients, 100k stored"], rows)


@table("calibration_transfer")
def calibration_transfer(src: Sources) -> str:
    """The default run's map beside the one chosen by transfer (plots/checks/calibration_transfer.json),
    on the report roles, with the analyzer's guarantee under each."""
    t = src.json_file("plots/checks/calibration_transfer.json")
    d = src.metrics("predict_obstacles")
    perf, ltt = d["performance"], d["analyzer"]["learn_then_test"]
    rows = [[f"path_cv (default): {perf['calibration_by']}", f3(perf["holdout"]["competency"]["ece"]),
             f3(perf["test"]["competency"]["ece"]), n(ltt["valid_thresholds"]), n(d["triage"]["competency"]["passed"])],
            [f"transfer: {t['calibration_by']}", f3(t["ece"]["holdout"]["ece"]), f3(t["ece"]["test"]["ece"]),
             n(t["analyzer_learn_then_test"]["valid_thresholds"]), n(t["triage_passed"])]]
    return md(["calibration_choice: map chosen", "ECE, holdout", "ECE, test world",
               "Learn-then-Test thresholds valid on calibrate", "triage frames passed"], rows)


@table("conditions")
def conditions(src: Sources) -> str:
    c = src.metrics("predict_obstacles")["conditions"]
    rows = [[name, ", ".join(c[key]["top_shap"]), ", ".join(c[key]["top_gini"]),
             f"{n(c[key]['top_overlap'])} of {n(c[key]['top'])}", f2(c[key]["spearman"])]
            for name, key in (("performance", "gini_performance"), ("strategy", "gini_strategy"))]
    return md(["predictor", "top mean abs. SHAP", "top Gini (random forest)", "overlap", "Spearman, all features"], rows)


@table("triage")
def triage(src: Sources) -> str:
    tr = src.metrics("predict_obstacles")["triage"]
    rows = []
    for name, side in (("competency analyzer", tr["competency"]), ("MSP threshold, same number passed",
                                                                  tr["msp_equal_coverage"])):
        ours = name.startswith("competency")
        rows.append([name, n(tr["flagged_unfamiliar"]) if ours else DASH, n(tr["flagged_low_expected"]) if ours else DASH,
                     n(side["passed"]), pct(side["passed_accuracy"]), pct(side["errors_caught_share"]),
                     pct(side["in_distribution_passed_share"])])
    return md(["", "flagged unfamiliar", "flagged low expected", "passed", "accuracy on passed", "errors caught",
               "in-distribution passed"], rows)


@table("analyzer_passed")
def analyzer_passed(src: Sources) -> str:
    an = src.metrics("predict_obstacles")["analyzer"]
    return md(["role", "passed", "accuracy on passed", "override recommended"],
              [[role, pct(d["share"]), pct(d.get("accuracy")), pct(an["override_share"][role])]
               for role, d in an["passed"].items()])


ANALYZER_COVERAGE_TARGET = 0.70      # the goal for in-distribution frames passed (not a result)


@table("analyzer_targets")
def analyzer_targets(src: Sources) -> str:
    pred = src.metrics("predict_obstacles")
    tr, ltt = pred["triage"]["competency"], pred["analyzer"]["learn_then_test"]
    acc, cov = tr["passed_accuracy"], tr["in_distribution_passed_share"]
    rows = [["accuracy on passed frames", pct(acc), f"≥ {pct(ltt['target_passed_accuracy'], 0)}",
             "met" if acc >= ltt["target_passed_accuracy"] else "missed"],
            ["in-distribution frames passed", pct(cov), f"≥ {pct(ANALYZER_COVERAGE_TARGET, 0)}",
             "met" if cov >= ANALYZER_COVERAGE_TARGET else "missed"]]
    return md(["analyzer (triage scenario)", "measured", "target", ""], rows)


@table("triage_frontier")
def triage_frontier(src: Sources) -> str:
    t = src.csv("plots/checks/triage_frontier.csv", ("role", "score", "target_coverage", "target_accuracy",
                                                    "accuracy_at_coverage", "accuracy_ci_low", "accuracy_ci_high",
                                                    "coverage_at_accuracy", "coverage_ci_low", "coverage_ci_high",
                                                    "ltt_passed_share"))
    cov, acc = pct(t["target_coverage"].iloc[0], 0), pct(t["target_accuracy"].iloc[0], 0)
    rows = [[r.role, r.score, f"{pct(r.accuracy_at_coverage)} [{pct(r.accuracy_ci_low)}, {pct(r.accuracy_ci_high)}]",
             f"{pct(r.coverage_at_accuracy)} [{pct(r.coverage_ci_low)}, {pct(r.coverage_ci_high)}]",
             DASH if missing(r.ltt_passed_share) else pct(r.ltt_passed_share)] for r in t.itertuples()]
    return md(["role", "score", f"passed accuracy at {cov} passed [95 %]", f"most passed at ≥ {acc} accuracy [95 %]",
               "Learn-then-Test certifies"], rows)


# ---- pursuit_competency.md ----------------------------------------------------------------------

@table("pre_game")
def pre_game(src: Sources) -> str:
    pg = src.metrics("predict_pursuit")["pre_game"]
    return md(["predictor", "AUROC", "Brier", "ECE"],
              [[k, f3(d["auroc"]), f3(d["brier"]), DASH if "bound" in k else f3(d["ece"])] for k, d in pg.items()])


@table("in_game")
def in_game(src: Sources) -> str:
    ig = src.metrics("predict_pursuit")["in_game"]
    rows = [[f"{t} s", n(d["live_test_games"]), f3(d["raw_prefix"]["auroc"]), f3(d["topics"]["auroc"]),
             f"{f2(d['strategy_accuracy'])} ({f2(d['strategy_majority_share'])})", f2(d["in_situ_commitment_auroc"])]
            for t, d in sorted(ig.items(), key=lambda kv: int(kv[0]))]
    return md(["t", "games still running", "AUROC, trees on the raw prefix", "AUROC, trees on the prefix's topics",
               "strategy accuracy (majority)", "in-situ commitment AUROC"], rows)


@table("supervisor")
def supervisor(src: Sources) -> str:
    sv = src.metrics("predict_pursuit")["supervisor"]
    base = src.metrics("predict_pursuit")["test_captures"]
    rows = [["always pursue", n(base), pct(0), pct(0), DASH]]
    for name, d in list(sv["energy_saved_at_max_lost"].items()) + list(sv["oracles"].items()):
        rows.append([name, n(d["captures"]), pct(d["captures_lost_share"]), pct(d["distance_saved_share"]),
                     f"{d['threshold']:g}" if "threshold" in d else DASH])
    return md(["rule", "captures", "captures lost", "distance saved", "θ"], rows)


@table("supervisor_theta_1")
def supervisor_theta_1(src: Sources) -> str:
    rows = []
    for rule in ("decide", "supervisor", "abort"):
        t = src.csv(f"plots/predict_pursuit/tradeoff_{rule}.csv", ("threshold", "captures", "distance_saved_share"))
        top = t.loc[t["threshold"].idxmax()]
        rows.append([rule, f2(top["threshold"]), n(top["captures"]), pct(top["distance_saved_share"])])
    return md(["rule", "θ", "captures kept", "distance saved"], rows)


PURSUIT_TARGETS = (("P(capture) before the game, AUROC", 0.90), ("P(capture) at 30 s in the game, AUROC", 0.90),
                   ("distance saved at the captures-lost limit", 0.30))     # the goals, not results


@table("pursuit_targets")
def pursuit_targets(src: Sources) -> str:
    pp = src.metrics("predict_pursuit")
    saved = pp["supervisor"]["energy_saved_at_max_lost"]
    measured = (max(d["auroc"] for k, d in pp["pre_game"].items() if "bound" not in k),
                pp["in_game"]["30"]["raw_prefix"]["auroc"], max(d["distance_saved_share"] for d in saved.values()))
    show = (f3, f3, pct)
    rows = [[label, fmt(v), f"≥ {fmt(target)}", "met" if v >= target else "missed"]
            for (label, target), v, fmt in zip(PURSUIT_TARGETS, measured, show)]
    return md(["goal (best predictor or rule)", "measured", "target", ""], rows)


# ---- rendering ----------------------------------------------------------------------------------

def value(src: Sources, ref: str, spec: str | None):
    stem, *keys = ref.split("/")
    node = src.metrics(stem)
    for key in keys:
        node = node[key]
    return fmt_value(node.data if isinstance(node, Node) else node, spec)


def render(template: str, src: Sources, name: str) -> str:
    """A template with its markers replaced; an unknown marker is an error naming the template."""
    def fill(m: re.Match) -> str:
        kind, ref, spec = m.group(1), m.group(2).strip(), m.group(3)
        if kind == "table":
            if ref not in TABLES:
                raise ReportError(f"{name}: unknown table {ref!r} (known: {', '.join(sorted(TABLES))})")
            return TABLES[ref](src)
        if spec is not None and spec not in FORMATS and not re.fullmatch(r"[,+]?\.?\d*[fegd%]?", spec):
            raise ReportError(f"{name}: unknown format {spec!r} in {m.group(0)}")
        return value(src, ref, spec)
    out = MARKER.sub(fill, template)
    if "{{" in out:
        raise ReportError(f"{name}: a marker that is not {{{{table:…}}}} or {{{{value:…}}}}: "
                          f"{out[out.index('{{'):][:60]!r}")
    return out


def build(root: Path = ROOT) -> dict[Path, str]:
    """Every generated file, by path relative to ``root``, as the generator would write it."""
    root, src = Path(root), Sources(root)
    out = {}
    for template in sorted((root / TEMPLATES).glob("*.md")):
        rel = TEMPLATES / template.name
        head = (f"<!-- Written by `python -m scripts.report` from {rel.as_posix()} and the committed metrics/ and "
                "plots/ files: edit the template, not this page. -->\n\n")
        out[PAGES / template.name] = head + render(template.read_text(), src, rel.as_posix())
    readme = (root / README).read_text()
    if not HEADLINE.search(readme):
        raise ReportError(f"{README}: no <!-- report:headline --> … <!-- /report --> block")
    table_md = TABLES["headline"](src)
    out[README] = HEADLINE.sub(lambda m: m.group(1) + table_md + "\n" + m.group(3), readme)
    return out


def stale(root: Path = ROOT) -> list[Path]:
    """The generated files whose committed text differs from what the generator writes now."""
    root = Path(root)
    return [rel for rel, text in build(root).items()
            if not (root / rel).is_file() or (root / rel).read_text() != text]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 naming each stale file")
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout (default: this one)")
    args = ap.parse_args()
    try:
        if args.check:
            bad = stale(args.root)
            for rel in bad:
                print(f"{rel}: differs from `python -m scripts.report`'s output", file=sys.stderr)
            sys.exit(1 if bad else 0)
        for rel, text in build(args.root).items():
            path = args.root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            if not path.is_file() or path.read_text() != text:
                path.write_text(text)
                print(f"wrote {rel}")
    except ReportError as exc:
        sys.exit(f"report: {exc}")


if __name__ == "__main__":
    main()

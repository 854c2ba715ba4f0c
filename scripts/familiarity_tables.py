"""The README's familiarity and failure-prediction tables, printed as Markdown from the committed metrics and plots files
(metrics/encode_obstacles.json, metrics/predict_obstacles.json, plots/encode_obstacles/*.csv), so
every figure there comes from a file a run wrote.

    python -m scripts.familiarity_tables
"""
from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

BASELINES = ("image_stats_probe", "msp", "energy", "max_logit", "react", "ash", "vim", "knn", "mahalanobis",
             "parce", "similar_count", "neg_kth_kl")
FRAME_TASKS = ("test_vs_holdout", "test_other_ground_vs_holdout", "test_own_ground_vs_holdout", "fault_vs_holdout",
               "fault_black_vs_holdout", "fault_ground_vs_holdout", "fault_sky_vs_holdout", "fault_tilted_vs_holdout",
               "fault_smeared_vs_holdout", "fault_vs_test")


def _f(x) -> str:
    return "—" if x is None else f"{x:.3f}"


def frame_table(fam: dict) -> str:
    scores = ("familiarity",) + BASELINES
    head = "| task (frames in / out) | " + " | ".join(s.replace("_", " ") for s in scores) + " |"
    rows = [head, "|" + "---|" * (len(scores) + 1)]
    for t in FRAME_TASKS:
        if t not in fam:
            continue
        d = fam[t]
        best = max(d[s]["auroc"] for s in BASELINES if s in d)
        cells = []
        for s in scores:
            if s not in d:
                cells.append("—")
                continue
            v = _f(d[s]["auroc"])
            cells.append(f"**{v}**" if (s == "familiarity" and d[s]["auroc"] > best) or
                         (s != "familiarity" and d[s]["auroc"] == best and d["familiarity"]["auroc"] <= best) else v)
        n = d["familiarity"]
        rows.append(f"| {t} ({n['n_in']:,} / {n['n_out']:,}) | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def property_table(fam: dict) -> str:
    rows = ["| test-world property | familiarity | image-statistics probe | best other baseline |", "|---|---|---|---|"]
    for t in sorted(k for k in fam if k.startswith("test_") and "_vs_holdout_" in k):
        d = fam[t]
        others = {s: d[s]["auroc"] for s in BASELINES if s in d and s != "image_stats_probe"}
        best = max(others, key=others.get)
        rows.append(f"| {t.split('_vs_')[0][5:]} | {_f(d['familiarity']['auroc'])} | "
                    f"{_f(d['image_stats_probe']['auroc'])} | {_f(others[best])} ({best}) |")
    return "\n".join(rows)


def window_table(win: dict) -> str:
    tasks = ("test_vs_holdout", "test_other_ground_vs_holdout", "test_own_ground_vs_holdout", "fault_vs_holdout")
    rows = ["| first N frames of a path | " + " | ".join(f"{t} (mean / KS)" for t in tasks) + " |",
            "|" + "---|" * (len(tasks) + 1)]
    for key in sorted((k for k in win if k.startswith("n")), key=lambda k: int(k[1:])):
        rows.append(f"| {key[1:]} | " + " | ".join(
            f"{_f(win[key][t]['mean'])} / {_f(win[key][t]['ks'])}" if t in win[key] else "—" for t in tasks) + " |")
    det = win.get("detection", {})
    lines = [f"Frames until detection (running mean of the last {det.get('window')} frames, threshold at "
             f"{det.get('false_alarm')} of calibrate paths ever alarming):", ""]
    for name in ("test", "test_other_ground", "test_own_ground", "fault_holdout"):
        if name in det:
            d = det[name]
            lines.append(f"- {name}: median {d['median_frames_to_detection']} frames, {100 * d['detected_share']:.1f} % "
                         f"of {d['paths']} paths detected; holdout paths that alarm: "
                         f"{100 * d['false_alarm_share_check']:.1f} %")
    return "\n".join(rows) + "\n\n" + "\n".join(lines)


def ablation_table(path: Path) -> str:
    t = pd.read_csv(path)
    cols = [c for c in t.columns if c.endswith("_vs_calibrate") or c.endswith("_vs_holdout")]
    rows = ["| variant | channels | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 2)]
    for _, r in t.iterrows():
        rows.append(f"| {r['variant']} | {r['channels']} | " + " | ".join(_f(r[c]) for c in cols) + " |")
    return "\n".join(rows)


def triage_table(pred: dict) -> str:
    tr = pred["triage"]
    rows = ["| | flagged unfamiliar | flagged low expected | passed | accuracy on passed | errors caught | "
            "in-distribution passed |", "|---|---|---|---|---|---|---|"]
    for name, side in (("competency analyzer", tr["competency"]), ("MSP threshold, same number passed",
                                                                  tr["msp_equal_coverage"])):
        un = tr["flagged_unfamiliar"] if name.startswith("competency") else "—"
        low = tr["flagged_low_expected"] if name.startswith("competency") else "—"
        acc = side["passed_accuracy"]
        rows.append(f"| {name} | {un} | {low} | {side['passed']} | {'—' if acc is None else f'{100 * acc:.1f} %'} | "
                    f"{100 * (side['errors_caught_share'] or 0):.1f} % | "
                    f"{100 * (side['in_distribution_passed_share'] or 0):.1f} % |")
    an = pred["analyzer"]
    lines = [f"Expected-accuracy threshold {an['min_expected_accuracy']} (Learn-then-Test on calibrate: "
             f"{an['learn_then_test']}). Passed frames by role: "
             + "; ".join(f"{r} {v['share']} passed at accuracy {v.get('accuracy', '—')}" for r, v in an["passed"].items())]
    return "\n".join(rows) + "\n\n" + "\n".join(lines)


def _ci(d: dict) -> str:
    return "—" if "mean" not in d else f"{d['mean']:+.3f} [{d['ci_low']:+.3f}, {d['ci_high']:+.3f}]"


def paired_table(paired: dict) -> str:
    """Ours minus each baseline, AUROC, with the paired path-bootstrap 95 % interval."""
    tasks = [t for t in ("test_vs_holdout", "test_own_ground_vs_holdout", "fault_vs_holdout") if t in paired]
    names = [b for b in BASELINES if any(b in paired[t] for t in tasks)]
    rows = ["| ours minus | " + " | ".join(tasks) + " |", "|" + "---|" * (len(tasks) + 1)]
    for b in names:
        rows.append(f"| {b.replace('_', ' ')} | " + " | ".join(_ci(paired[t].get(b, {})) for t in tasks) + " |")
    return "\n".join(rows)


FAILURE_SCORES = ("competency", "competency_text", "competency_similarity", "competency_topics_only", "msp",
                  "confidnet", "trust_score", "knn_familiarity", "familiarity")


def failure_table(pred: dict) -> str:
    """Failure prediction per score: AUROC / AURC / AUGRC on the raw score, ECE on the calibrated one."""
    perf = pred["performance"]
    sets = [s for s in ("holdout", "test") if s in perf]
    head = " | ".join(f"{s} ({perf[s]['_frames']['n']:,}, {perf[s]['_frames']['errors']:,} errors)" for s in sets)
    rows = [f"| score | {head} |", "|" + "---|" * (len(sets) + 1)]
    for name in FAILURE_SCORES:
        if name not in perf[sets[0]]:
            continue
        cells = []
        for s in sets:
            d = perf[s][name]
            ece = "—" if d.get("ece") is None else f"{d['ece']:.3f}"
            cells.append(f"{_f(d['auroc'])} / {_f(d['aurc'])} / {_f(d['augrc'])} / {ece}")
        rows.append(f"| {name.replace('_', ' ')} | " + " | ".join(cells) + " |")
    lines = [f"Chosen: {perf['model']} on {perf['features']} from {perf['source']} frames "
             f"({perf['fitted_frames']:,} fitted; choose-role AUROC {perf['choose_auroc']}); calibration "
             f"{perf['calibration']} on {' + '.join(perf['calibration_roles'])}.", "",
             "| competency minus | " + " | ".join(f"{s} AUROC" for s in sets) + " | "
             + " | ".join(f"{s} AURC" for s in sets) + " |", "|" + "---|" * (2 * len(sets) + 1)]
    for other in ("msp", "competency_text", "confidnet"):
        key = f"competency_minus_{other}"
        if key in perf[sets[0]]:
            lines.append(f"| {other.replace('_', ' ')} | " + " | ".join(_ci(perf[s][key]) for s in sets) + " | "
                         + " | ".join(_ci(perf[s][key + "_aurc"]) for s in sets) + " |")
    ece = {s: perf[s]["competency"].get("ece_calibrate_only_map") for s in sets}
    lines += ["", "ECE of the chosen predictor with the map fitted on calibrate alone: "
              + ", ".join(f"{s} {_f(v)}" for s, v in ece.items())]
    return "\n".join(rows) + "\n\n" + "\n".join(lines)


def main() -> None:
    enc = json.loads(Path("metrics/encode_obstacles.json").read_text())
    pred = json.loads(Path("metrics/predict_obstacles.json").read_text())
    m = enc["familiarity_model"]
    print(f"Familiarity: channels {' + '.join(m['channels'])}, rule {m['rule']}, threshold {m['threshold']}\n")
    print(frame_table(enc["familiarity"]), "\n")
    if enc.get("familiarity_paired"):
        print(paired_table(enc["familiarity_paired"]), "\n")
    print(property_table(enc["familiarity"]), "\n")
    print(window_table(enc["familiarity_window"]), "\n")
    print(ablation_table(Path("plots/encode_obstacles/novelty_ablation.csv")), "\n")
    print(triage_table(pred), "\n")
    print(failure_table(pred))


if __name__ == "__main__":
    main()

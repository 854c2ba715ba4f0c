"""The results pages and the README's headline table are what `python -m scripts.report` writes
from the committed metrics and plots files (no data/ needed): a hand-typed or stale figure fails."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from scripts import report

ROOT = report.ROOT


def _copy(tmp_path: Path) -> Path:
    """A scratch checkout: the metrics, plots (CSVs, JSON checks), templates, pages and README (small files)."""
    for rel in ("metrics", "docs/results"):
        shutil.copytree(ROOT / rel, tmp_path / rel)
    for src in [*ROOT.glob("plots/**/*.csv"), *ROOT.glob("plots/checks/**/*.json")]:
        (tmp_path / src.relative_to(ROOT)).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src, tmp_path / src.relative_to(ROOT))
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    return tmp_path


def _edit_json(root: Path, stem: str, edit) -> None:
    path = root / "metrics" / f"{stem}.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_committed_pages_match_the_metrics():
    built = report.build(ROOT)
    assert set(built) == {report.README, *(report.PAGES / t.name for t in (ROOT / report.TEMPLATES).glob("*.md"))}
    stale = [str(rel) for rel, text in built.items() if (ROOT / rel).read_text() != text]
    assert not stale, f"rerun `python -m scripts.report`: {', '.join(stale)} differ from the metrics"


def test_every_page_is_written_and_linked_from_the_readme():
    readme = (ROOT / "README.md").read_text()
    for name in ("pursuit", "introspection", "obstacle_world_and_encoder", "predictors_and_analyzer",
                 "pursuit_competency"):
        assert (ROOT / report.TEMPLATES / f"{name}.md").is_file()
        assert f"docs/results/{name}.md" in readme
    assert len(readme.splitlines()) <= 200


def _bump_first_digit(path: Path, row_start: str) -> None:
    """Change one digit of the first table row that starts with ``row_start``, as a hand edit would."""
    text = path.read_text()
    row = next(line for line in text.splitlines() if line.startswith(row_start))
    cells = row.split("|")
    i = next(k for k, c in enumerate(cells) if k > 1 and any(ch.isdigit() for ch in c))
    j = next(k for k, ch in enumerate(cells[i]) if ch.isdigit())
    cells[i] = cells[i][:j] + str((int(cells[i][j]) + 1) % 10) + cells[i][j + 1:]
    path.write_text(text.replace(row, "|".join(cells), 1))


def test_a_hand_edited_number_is_caught(tmp_path):
    root = _copy(tmp_path)
    assert report.stale(root) == []
    _bump_first_digit(root / "docs/results/pursuit.md", "| DDPG, full observation |")
    assert report.stale(root) == [Path("docs/results/pursuit.md")]


def test_a_hand_edited_headline_is_caught(tmp_path):
    root = _copy(tmp_path)
    _bump_first_digit(root / "README.md", "| obstacles: familiarity AUROC")
    assert report.stale(root) == [report.README]


def test_a_changed_metric_makes_the_pages_stale(tmp_path):
    root = _copy(tmp_path)
    _edit_json(root, "record_pursuit", lambda d: d["captures"].update(intercept=1400))
    assert set(report.stale(root)) == {report.README, Path("docs/results/pursuit.md")}


def test_a_check_from_another_run_than_the_metrics_is_refused(tmp_path):
    root = _copy(tmp_path)
    _edit_json(root, "encode_obstacles", lambda d: d["familiarity"]["fault_vs_holdout"]["familiarity"].update(auroc=0.95))
    with pytest.raises(report.ReportError, match=r"familiarity_intervals\.csv: fault_vs_holdout .*rerun"):
        report.TABLES["familiarity_targets"](report.Sources(root))
    _edit_json(root, "predict_obstacles", lambda d: d["performance"]["test"]["msp"].update(auroc=0.5))
    with pytest.raises(report.ReportError, match=r"failure_ceiling\.csv: .*rerun"):
        report.TABLES["failure_ceiling"](report.Sources(root))
    _edit_json(root, "record_obstacles", lambda d: d.update(frames=-1))
    with pytest.raises(report.ReportError, match=r"texture_channels_trial/: recorded from another classifier run"):
        report.TABLES["texture_channels_trial"](report.Sources(root))


def test_a_missing_key_names_the_file_and_key(tmp_path):
    root = _copy(tmp_path)
    _edit_json(root, "predict_obstacles", lambda d: d["triage"].pop("competency"))
    with pytest.raises(report.ReportError, match=r"metrics/predict_obstacles\.json: no key 'triage/competency'"):
        report.build(root)


def test_a_missing_file_is_named(tmp_path):
    root = _copy(tmp_path)
    (root / "metrics/cluster_pursuit.json").unlink()
    with pytest.raises(report.ReportError, match=r"metrics/cluster_pursuit\.json: missing"):
        report.build(root)
    (root / "plots/train_pursuit/levers.csv").unlink()
    with pytest.raises(report.ReportError, match=r"levers\.csv: missing"):
        report.TABLES["pursuit_levers"](report.Sources(root))


def test_an_unknown_marker_is_an_error():
    src = report.Sources(ROOT)
    with pytest.raises(report.ReportError, match="unknown table 'nope'"):
        report.render("{{table:nope}}", src, "t.md")
    with pytest.raises(report.ReportError, match="no key 'captures/nobody'"):
        report.render("{{value:record_pursuit/captures/nobody|n}}", src, "t.md")
    assert report.render("{{value:record_pursuit/capturable_share|pct}}", src, "t.md").endswith(" %")


def test_the_sections_of_the_rerun_render_when_present(tmp_path):
    """captures_over_seeds and train_pursuit_residual.json are optional only until the rerun writes them."""
    root = _copy(tmp_path)
    seeds = {"per_seed": {"3": 1181, "4": 1100}, "mean": 1140.5, "ci_low": 1050.0, "ci_high": 1230.0,
             "seeds_above": {"intercept": 0}}
    _edit_json(root, "record_pursuit", lambda d: d.update(
        captures_over_seeds={"full": seeds},
        captures_over_seeds_differences={"full_minus_no_covariance": {
            "mean": 250.0, "ci_low": 200.0, "ci_high": 300.0, "share_of_draws_above_0": 1.0}}))
    full = json.loads((root / "metrics/train_pursuit_full.json").read_text())
    (root / "metrics/train_pursuit_residual.json").write_text(json.dumps(
        {**full, "seeds": {"select_capture_rate": {"3": 0.31, "4": 0.30}, "best_step": {"3": 0, "4": 10000},
                           "select_capture_rate_mean": 0.305}}))
    src = report.Sources(root)
    over = report.TABLES["pursuit_seeds"](src)
    assert "| full | 3: 1,181, 4: 1,100 | 1,140.5 [1,050.0, 1,230.0] | intercept 0 |" in over
    assert "| full − no_covariance | +250.0 [+200.0, +300.0] | 100.0 % |" in over
    assert "3: 0.310, 4: 0.300 (mean 0.305)" in report.TABLES["pursuit_training"](src)
    committed = report.TABLES["pursuit_seeds"](report.Sources(ROOT))
    if "captures_over_seeds" not in json.loads((ROOT / "metrics/record_pursuit.json").read_text()):
        assert "| — | — | — | — |" in committed

"""train_pursuit's jobs on Ray give the files a serial run gives (issue 23 §3), on tiny params.

A temp copy of the repo with the tiny params and two seeds of one variant: the stage runs once with
``--executor serial`` and once with ``--executor ray`` (a local Ray instance on 2 CPUs, both jobs at
once). Every output must match: the metrics, the validation logs, the dvclive series (none of them
holds a wall clock: those go to the uncommitted timings file) and each SB3 zip byte for byte (the
networks, optimisers and BN statistics; the zips hold no clock, so two runs write the same bytes).
"""
from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import pandas as pd
import pytest
import yaml

from tests.integration.test_pipeline import copy_repo, run, write_tiny_params

pytestmark = pytest.mark.slow
TIMEOUT_S = 900
VARIANT = "full"


def _outputs(root: Path) -> dict[str, Path]:
    out = {p.relative_to(root).as_posix(): p for p in (root / "data/train").rglob("*.zip")}
    out.update({p.relative_to(root).as_posix(): p for p in (root / "plots/train_pursuit" / VARIANT).rglob("*")
                if p.is_file()})
    out[f"metrics/train_pursuit_{VARIANT}.json"] = root / f"metrics/train_pursuit_{VARIANT}.json"
    return out


def _same_zip(a: Path, b: Path) -> None:
    """Byte for byte (the zips carry no clock: stable_zip and the excluded wall-clock fields); on a
    difference, name the member."""
    if a.read_bytes() == b.read_bytes():
        return
    za, zb = zipfile.ZipFile(a), zipfile.ZipFile(b)
    assert za.namelist() == zb.namelist(), f"{a.name}: different members"
    for name in za.namelist():
        assert za.read(name) == zb.read(name), f"{a.name}: member {name} differs"
    raise AssertionError(f"{a.name}: same members, different zip metadata")


def test_two_seeds_on_ray_write_what_two_seeds_in_series_write(tmp_path):
    root = copy_repo(tmp_path / "repo")
    params = write_tiny_params(root)
    params["train"]["pursuit"].update(extra_seeds=[5], seed_variants=[VARIANT])
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    run(root, "python", "-m", "stages.simulate.pursuit", timeout=TIMEOUT_S)
    run(root, "python", "-m", "stages.train.pursuit", "--variants", VARIANT, "--executor", "serial", timeout=TIMEOUT_S)
    serial = {k: tmp_path / "serial" / k for k in _outputs(root)}
    for rel, dst in serial.items():
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, dst)
    timings = json.loads((root / "data/train/pursuit_timings.json").read_text())
    assert timings["executor"] == "serial" and timings["jobs"] == 2
    shutil.rmtree(root / "data/train")
    shutil.rmtree(root / "plots/train_pursuit" / VARIANT)

    proc = run(root, "env", "CAML_RAY_CPUS=2", "python", "-m", "stages.train.pursuit", "--variants", VARIANT,
               "--executor", "ray", timeout=TIMEOUT_S)
    assert "Ray: local instance on 2 CPUs" in proc.stderr
    parallel = _outputs(root)
    assert sorted(parallel) == sorted(serial), "the two runs wrote different files"
    assert f"data/train/pursuit_seeds/{VARIANT}_seed5.zip" in parallel
    for rel, path in parallel.items():
        if rel.endswith(".zip"):
            _same_zip(serial[rel], path)
        elif rel.endswith("validation.csv") or rel.endswith("seeds.csv"):
            assert "wall_min" not in pd.read_csv(path).columns, f"{rel}: a wall clock in a committed file"
            pd.testing.assert_frame_equal(pd.read_csv(serial[rel]), pd.read_csv(path))
        elif rel.endswith(".tsv"):      # dvclive's series, with no wall clock among them
            assert not rel.endswith("wall_min.tsv"), f"{rel}: a wall clock in a committed file"
            pd.testing.assert_frame_equal(pd.read_csv(serial[rel], sep="\t"), pd.read_csv(path, sep="\t"))
        elif rel.endswith(".json"):     # the stage's metrics and dvclive's summary: the same, no wall clock
            a, b = json.loads(serial[rel].read_text()), json.loads(path.read_text())
            assert "wall_min" not in a, rel
            assert a == b, rel
        else:
            raise AssertionError(f"unexpected output {rel}")
    assert json.loads((root / "data/train/pursuit_timings.json").read_text())["executor"] == "ray"

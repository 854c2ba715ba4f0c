"""train_pursuit's jobs on Ray give the files a serial run gives (issue 23 §3), on tiny params.

A temp copy of the repo with the tiny params and two seeds of one variant: the stage runs once with
``--executor serial`` and once with ``--executor ray`` (a local Ray instance on 2 CPUs, both jobs at
once). Every output must match: the metrics, the validation logs (less their wall-clock column), the
dvclive series (less their timestamps) and each SB3 zip member by member — the networks, optimisers
and BN statistics bit for bit; of the zip's ``data`` only SB3's own wall-clock fields (``start_time``,
each episode's ``t``) may differ, as they do between any two serial runs.
"""
from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import pandas as pd
import pytest
import torch as th
import yaml
from stable_baselines3.common.save_util import json_to_data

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
    za, zb = zipfile.ZipFile(a), zipfile.ZipFile(b)
    assert za.namelist() == zb.namelist()
    for name in za.namelist():
        if name != "data":
            assert za.read(name) == zb.read(name), f"{a.name}: member {name} differs"
            continue
        da, db = json_to_data(za.read(name).decode()), json_to_data(zb.read(name).decode())
        assert da.keys() == db.keys()
        for key in da:
            if key == "start_time":
                continue
            x, y = da[key], db[key]
            if key == "ep_info_buffer":
                x, y = ([{k: v for k, v in e.items() if k != "t"} for e in run_] for run_ in (x, y))
            if isinstance(x, list) and x and isinstance(x[0], th.Tensor):
                assert all(th.equal(u, v) for u, v in zip(x, y)), f"{a.name}: data[{key}] differs"
            elif not callable(x) and not hasattr(x, "shape"):
                assert x == y, f"{a.name}: data[{key}] differs"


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
            pd.testing.assert_frame_equal(pd.read_csv(serial[rel]).drop(columns="wall_min"),
                                          pd.read_csv(path).drop(columns="wall_min"))
        elif rel.endswith(".tsv"):      # dvclive's series: all but the wall clock's
            if not rel.endswith("wall_min.tsv"):
                a, b = pd.read_csv(serial[rel], sep="\t"), pd.read_csv(path, sep="\t")
                pd.testing.assert_frame_equal(a.drop(columns="timestamp", errors="ignore"),
                                              b.drop(columns="timestamp", errors="ignore"))
        elif rel.endswith(".json"):     # the stage's metrics; dvclive's summary less its wall clock
            a, b = json.loads(serial[rel].read_text()), json.loads(path.read_text())
            a.pop("wall_min", None), b.pop("wall_min", None)
            assert a == b, rel
        else:
            raise AssertionError(f"unexpected output {rel}")
    assert json.loads((root / "data/train/pursuit_timings.json").read_text())["executor"] == "ray"

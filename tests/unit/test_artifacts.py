"""Parquet artifacts: schemas, provenance metadata, atomic writes, and clear errors on bad files."""
from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from stages import artifacts
from stages.artifacts import ArtifactError, Schema, atomic_path, read_table, table_writer, write_table
from stages.params import PursuitScenarioParams, to_dict
from stages.simulate.scenarios import SCENARIO_SCHEMA

TOY = Schema("toy", 3, pa.schema([
    ("game_id", pa.int64()),
    ("label", pa.string()),
    ("value", pa.float32()),
    ("vec", pa.list_(pa.float32(), 3)),
    ("ok", pa.bool_()),
]))
OTHER = Schema("other", 1, TOY.arrow)
TOY_V4 = Schema("toy", 4, TOY.arrow)


def toy_columns(n: int = 5) -> dict:
    return {"game_id": np.arange(n), "label": [f"g{i}" for i in range(n)],
            "value": np.linspace(0, 1, n), "vec": [[i, i + 0.5, -i] for i in range(n)],
            "ok": np.arange(n) % 2 == 0}


def _leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_round_trip_with_metadata(tmp_path):
    params = {"seed": 3, "nested": {"a": [1, 2]}}
    path = write_table(toy_columns(), tmp_path / "toy.parquet", TOY, params)
    table = read_table(path, TOY)
    assert table.schema.remove_metadata().equals(TOY.arrow)
    assert table.column("game_id").to_pylist() == list(range(5))
    assert table.column("label").to_pylist() == [f"g{i}" for i in range(5)]
    np.testing.assert_allclose(table.column("value").to_numpy(), np.linspace(0, 1, 5), rtol=1e-6)
    assert table.column("vec").to_pylist()[2] == [2.0, 2.5, -2.0]
    assert table.column("ok").to_pylist() == [True, False, True, False, True]
    meta = pq.ParquetFile(path).schema_arrow.metadata
    assert meta[b"caml.schema"] == b"toy" and meta[b"caml.schema_version"] == b"3"
    assert json.loads(meta[b"caml.params"]) == params
    assert artifacts.read_params(path) == params
    assert pq.ParquetFile(path).metadata.row_group(0).column(0).compression == "ZSTD"
    assert _leftovers(tmp_path) == ["toy.parquet"]
    # a column subset reads too
    assert read_table(path, TOY, columns=["label"]).column_names == ["label"]


def test_named_artifacts_under_a_root(tmp_path):
    params = PursuitScenarioParams(n_train=2, n_test=3)
    cols = {f.name: np.zeros(2, dtype=f.type.to_pandas_dtype()) for f in SCENARIO_SCHEMA.arrow}
    path = artifacts.write(cols, "simulate/pursuit_x", SCENARIO_SCHEMA, to_dict(params), root=tmp_path)
    assert path == tmp_path / "simulate" / "pursuit_x.parquet"
    assert artifacts.read("simulate/pursuit_x", SCENARIO_SCHEMA, root=tmp_path).num_rows == 2
    assert artifacts.read_params(path)["game"]["capture_radius"] == 50.0


def test_write_a_table_casts_to_the_schema(tmp_path):
    t = pa.table({k: pa.array(v) for k, v in toy_columns().items()})      # value as float64 here
    path = write_table(t, tmp_path / "t.parquet", TOY)
    assert read_table(path, TOY).schema.field("value").type == pa.float32()


def test_missing_column_in_a_dict_raises(tmp_path):
    cols = toy_columns()
    del cols["value"]
    with pytest.raises(ArtifactError, match="value"):
        write_table(cols, tmp_path / "t.parquet", TOY)
    assert _leftovers(tmp_path) == []


def test_table_with_other_columns_raises(tmp_path):
    t = pa.table({"game_id": [1], "label": ["a"]})
    with pytest.raises(ArtifactError, match="toy"):
        write_table(t, tmp_path / "t.parquet", TOY)
    assert _leftovers(tmp_path) == []


def test_reading_another_schema_raises_naming_the_path(tmp_path):
    path = write_table(toy_columns(), tmp_path / "toy.parquet", TOY)
    with pytest.raises(ArtifactError) as exc:
        read_table(path, OTHER)
    assert str(path) in str(exc.value) and "other" in str(exc.value) and "toy" in str(exc.value)
    with pytest.raises(ArtifactError, match="v4") as exc:
        read_table(path, TOY_V4)
    assert str(path) in str(exc.value)


def test_reading_a_plain_parquet_file_raises(tmp_path):
    path = tmp_path / "plain.parquet"
    pq.write_table(pa.table({"a": [1, 2]}), path)
    with pytest.raises(ArtifactError, match="none") as exc:
        read_table(path, TOY)
    assert str(path) in str(exc.value)


def test_same_name_other_columns_raises(tmp_path):
    drifted = Schema("toy", 3, pa.schema([("game_id", pa.int64()), ("label", pa.string())]))
    path = write_table({"game_id": [1], "label": ["a"]}, tmp_path / "d.parquet", drifted)
    with pytest.raises(ArtifactError, match="columns") as exc:
        read_table(path, TOY)
    assert str(path) in str(exc.value)


def test_random_bytes_raise_naming_the_path(tmp_path):
    path = tmp_path / "junk.parquet"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ArtifactError) as exc:
        read_table(path, TOY)
    assert str(path) in str(exc.value)


def test_empty_file_raises(tmp_path):
    path = tmp_path / "empty.parquet"
    path.write_bytes(b"")
    with pytest.raises(ArtifactError, match="empty.parquet"):
        read_table(path, TOY)


@pytest.mark.parametrize("keep", [0.5, 0.9])
def test_truncated_parquet_raises_naming_the_path(tmp_path, keep):
    path = write_table(toy_columns(200), tmp_path / "toy.parquet", TOY)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(ArtifactError) as exc:
        read_table(path, TOY)
    assert str(path) in str(exc.value)


def test_missing_artifact_raises_and_says_how_to_make_it(tmp_path):
    with pytest.raises(ArtifactError, match="dvc repro") as exc:
        read_table(tmp_path / "none.parquet", TOY)
    assert "none.parquet" in str(exc.value)


def test_atomic_path_renames_only_on_success(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp != target
        tmp.write_text("hello")
        assert not target.exists()
    assert target.read_text() == "hello"
    assert _leftovers(target.parent) == ["out.txt"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask          # not mkstemp's private 0600


def test_atomic_path_failure_leaves_nothing(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError, match="midway"):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("midway")
    assert _leftovers(tmp_path) == []


def test_table_writer_failure_leaves_no_file_and_no_temp(tmp_path):
    target = tmp_path / "steps.parquet"
    batch = pa.table({k: pa.array(v) for k, v in toy_columns().items()}).cast(TOY.arrow)
    with pytest.raises(RuntimeError, match="killed"):
        with table_writer(target, TOY, {"p": 1}) as writer:
            writer.write_table(batch)
            writer.write_table(batch)
            raise RuntimeError("killed")
    assert not target.exists()
    assert _leftovers(tmp_path) == []


def test_table_writer_failure_keeps_the_previous_file(tmp_path):
    target = write_table(toy_columns(3), tmp_path / "steps.parquet", TOY)
    before = target.read_bytes()
    batch = pa.table({k: pa.array(v) for k, v in toy_columns(7).items()}).cast(TOY.arrow)
    with pytest.raises(KeyboardInterrupt):
        with table_writer(target, TOY) as writer:
            writer.write_table(batch)
            raise KeyboardInterrupt
    assert target.read_bytes() == before
    assert _leftovers(tmp_path) == ["steps.parquet"]


def test_table_writer_success_writes_row_groups(tmp_path):
    target = tmp_path / "steps.parquet"
    batch = pa.table({k: pa.array(v) for k, v in toy_columns().items()}).cast(TOY.arrow)
    with table_writer(target, TOY, {"p": 1}) as writer:
        writer.write_table(batch)
        writer.write_table(batch)
        assert not target.exists()
    t = read_table(target, TOY)
    assert t.num_rows == 10 and pq.ParquetFile(target).num_row_groups == 2
    assert artifacts.read_params(target) == {"p": 1}
    assert _leftovers(tmp_path) == ["steps.parquet"]


def test_write_json_and_metrics(tmp_path):
    path = artifacts.write_metrics("x", {"captures": {"pn": 3}, "rate": np.float32(0.5)}, root=tmp_path)
    assert json.loads(path.read_text()) == {"captures": {"pn": 3}, "rate": 0.5}
    assert _leftovers(tmp_path) == ["x.json"]
    assert os.access(path, os.R_OK)

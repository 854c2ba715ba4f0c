"""predict_obstacles' inputs and outputs: where they live, their schemas, every frame's role, and the
frames joined from the upstream stages (one row per frame, the matrices beside the table)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from stages import artifacts
from stages.cluster.obstacles.frames import STRATEGIES, STRATEGIES_SCHEMA
from stages.encode import bank as bank_mod
from stages.encode.bank import FAMILIARITY_SCHEMA
from stages.record.recording import read_obstacle_recording

OUT = artifacts.DATA_DIR / "predict"
MODELS = OUT / "obstacle_models"
PLOTS = artifacts.PLOTS_DIR / "predict_obstacles"
TOPICS = "encode/obstacle_topics"
FAMILIARITY = "encode/obstacle_familiarity"
TOPIC_LABELS = "encode/obstacle_topic_labels"
BANK = "cluster/obstacle_memory_bank"
ASSESSMENTS = "predict/obstacle_assessments"
SHAP_VALUES = "predict/obstacle_shap"
EVAL_SETS = ("holdout", "test", "fault")


def assessments_schema() -> artifacts.Schema:
    return artifacts.Schema("obstacle_assessments", 1, pa.schema([
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("role", pa.string(), nullable=False),        # roles(): fit / calibrate / holdout / test / fault / ...
        pa.field("property", pa.string(), nullable=False),
        pa.field("correct", pa.bool_(), nullable=False),
        pa.field("strategy", pa.int32(), nullable=False),     # the clusterer's (the truth to predict)
        pa.field("predicted_strategy", pa.int32(), nullable=False),
        pa.field("strategy_probability", pa.float32(), nullable=False),
        pa.field("expected_accuracy", pa.float32(), nullable=False),
        pa.field("expected_accuracy_similarity", pa.float32(), nullable=False),
        pa.field("msp", pa.float32(), nullable=False),
        pa.field("trust_score", pa.float32(), nullable=False),
        pa.field("confidnet", pa.float32(), nullable=False),
        pa.field("knn", pa.float32(), nullable=False),
        pa.field("similar_count", pa.int64(), nullable=False),
        pa.field("familiar", pa.bool_(), nullable=False),
        pa.field("decision", pa.string(), nullable=False),
        pa.field("reasons", pa.list_(pa.string()), nullable=False),
        pa.field("statements", pa.list_(pa.string()), nullable=False),
    ]))


def shap_schema(n_perf: int, n_strategy: int) -> artifacts.Schema:
    return artifacts.Schema("obstacle_shap", 1, pa.schema([
        pa.field("frame_id", pa.int64(), nullable=False),
        pa.field("performance", pa.list_(pa.float32(), n_perf), nullable=False),
        pa.field("strategy", pa.list_(pa.float32(), n_strategy), nullable=False),  # of the predicted strategy
    ]))


def roles(frame_role: np.ndarray, fault: np.ndarray) -> np.ndarray:
    """This stage's role of each frame, from the recording's (stages.record.roles): the broken frames
    of both report sets of fault episodes are its ``fault``; their healthy frames before the knock are
    ``before_fault`` (reported nowhere here), and the choose-only fault and shift frames it does not use."""
    role = np.asarray(frame_role, dtype=object).copy()
    episode = np.isin(role, ("fault_holdout", "fault_test"))
    role[episode & np.asarray(fault, bool)] = "fault"
    role[episode & ~np.asarray(fault, bool)] = "before_fault"
    for need in ("fit", "calibrate", "holdout"):
        if not (role == need).any():
            raise ValueError(f"predict_obstacles: no {need!r} frames in the recording's roles "
                             "(rerun record_obstacles with more held-out paths)")
    return role


@dataclass
class Frames:
    """Every frame of the recording: ``table`` (one row per frame: recording, familiarity, strategy),
    ``topics`` (frames × topics) and ``acts`` (frames × the classifier's 4096 activations), row-aligned;
    ``role`` its role here (:func:`roles`)."""

    table: pd.DataFrame
    topics: np.ndarray
    acts: np.ndarray
    role: np.ndarray

    def column(self, name: str, dtype=None) -> np.ndarray:
        return self.table[name].to_numpy(dtype)

    def masks(self, *names: str) -> list[np.ndarray]:
        """One boolean row mask per role name."""
        return [self.role == name for name in names]


def load_inputs() -> Frames:
    """The recording, topics, familiarity and strategy of every frame, joined and checked by frame id."""
    meta, acts = read_obstacle_recording()
    tp = artifacts.artifact_path(TOPICS)
    sch = pq.read_schema(tp)
    topics = artifacts.read(TOPICS, bank_mod.topics_schema(sch.field("topics").type.list_size,
                                                            sch.field("layout").type.list_size),
                            columns=["frame_id", "topics"])
    fam = artifacts.read(FAMILIARITY, FAMILIARITY_SCHEMA).to_pandas()
    strat = artifacts.read(STRATEGIES, STRATEGIES_SCHEMA, columns=["frame_id", "strategy", "strategy_label",
                                                                   "x", "y"]).to_pandas()
    ids = meta["frame_id"].to_numpy()
    for name, other in ((TOPICS, topics.column("frame_id").to_numpy()), (FAMILIARITY, fam["frame_id"].to_numpy()),
                        (STRATEGIES, strat["frame_id"].to_numpy())):
        if not np.array_equal(ids, other):
            raise artifacts.ArtifactError(f"{artifacts.artifact_path(name)}: frame ids do not match the recording "
                                          "(rerun the stages upstream: dvc repro)")
    table = pd.concat([meta.reset_index(drop=True), fam.drop(columns="frame_id"),
                       strat.drop(columns="frame_id")], axis=1)
    return Frames(table, bank_mod.topic_matrix(topics).astype(np.float64), acts,
                  roles(table["role"].to_numpy(), table["fault"].to_numpy(bool)))


def bank_encoder_version() -> str | None:
    """The encoder version the memory bank was written with (every predictor records it), after checking
    that the bank's experiences all carry a strategy."""
    bank_path = artifacts.artifact_path(BANK)
    bank_strat = pq.read_table(bank_path, columns=["strategy"]).column("strategy").to_numpy()
    if np.isnan(bank_strat.astype(float)).any():
        raise artifacts.ArtifactError(f"{bank_path}: memory bank has experiences without a strategy "
                                      "(rerun cluster_obstacles)")
    return (artifacts.read_params(bank_path) or {}).get("encoder_version")

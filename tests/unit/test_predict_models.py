"""The competency predictors' models: fit, persistence (bitwise round trip, refused headers),
width checks, seeding and the calibration maps, on small synthetic problems."""
import json

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits

from stages.artifacts import ArtifactError
from stages.params import MLPParams, TreeModelParams
from stages.predict.models import (PREDICTOR_SCHEMA, PREDICTOR_VERSION, Calibration, Predictor,
                                   TorchMLPClassifier, header_path, make_model)

FEATURES = ["a", "b", "c", "d", "e"]
CLASSES = [3, 5, 8]                      # non-contiguous ids: the labels must survive the round trip
MLP = MLPParams(hidden=(16,), epochs=5, lr=1e-2, batch_size=32)
SUFFIX = {"hgb": ".joblib", "mlp": ".pt"}


@pytest.fixture(scope="module")
def data():
    """240 rows, 5 features; the class is the argmax of three linear scores of the first two."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(240, 5))
    scores = np.stack([X[:, 0], X[:, 1], -X[:, 0] - X[:, 1]], axis=1)
    y = np.asarray(CLASSES)[np.argmax(scores, axis=1)]
    return X, y


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One thread for torch and both OpenMP runtimes (torch's and scikit-learn's): two spinning
    thread pools on a 2-core machine make a 0.1 s tree fit take seconds."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    with threadpool_limits(limits=1):
        yield
    torch.set_num_threads(before)


def fitted(kind, X, y, seed=0, mlp=MLP):
    return make_model(kind, TreeModelParams(), mlp, seed).fit(X, y)


@pytest.fixture(scope="module", params=["hgb", "mlp"])
def predictor(request, data):
    X, y = data
    model = fitted(request.param, X, y)
    return Predictor(request.param, model, FEATURES, [int(c) for c in model.classes_],
                     Calibration("sigmoid", a=2.0, b=-1.0), {"encoder_version": "enc-7"})


def test_fit_learns_the_problem(predictor, data):
    X, y = data
    p = predictor.proba(X)
    assert p.shape == (240, 3) and p.dtype == np.float64
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)
    assert predictor.classes == CLASSES
    assert set(np.unique(predictor.predict(X))) <= set(CLASSES)
    assert (predictor.predict(X) == y).mean() > 0.8      # chance is ~1/3


def test_save_load_is_bitwise_identical(predictor, data, tmp_path):
    X, _ = data
    path = tmp_path / f"strategy{SUFFIX[predictor.kind]}"
    assert predictor.save(path) == path
    header = json.loads(header_path(path).read_text())
    assert header["schema"] == PREDICTOR_SCHEMA and header["version"] == PREDICTOR_VERSION
    assert header["kind"] == predictor.kind and header["model_file"] == path.name
    assert header["classes"] == CLASSES and header["feature_names"] == FEATURES

    loaded = Predictor.load(path)
    assert loaded.kind == predictor.kind
    assert loaded.feature_names == FEATURES and loaded.classes == CLASSES
    assert loaded.calibration == Calibration("sigmoid", a=2.0, b=-1.0)
    assert loaded.info == {"encoder_version": "enc-7"}
    np.testing.assert_array_equal(loaded.proba(X), predictor.proba(X))
    np.testing.assert_array_equal(loaded.predict(X), predictor.predict(X))
    assert not list(tmp_path.glob("*.tmp"))               # atomic writes leave no temp files


@pytest.mark.parametrize("field, value", [("schema", "caml.something_else"), ("version", PREDICTOR_VERSION + 1)])
def test_load_refuses_another_schema_or_version(predictor, tmp_path, field, value):
    path = predictor.save(tmp_path / f"perf{SUFFIX[predictor.kind]}")
    hp = header_path(path)
    header = json.loads(hp.read_text())
    header[field] = value
    hp.write_text(json.dumps(header))
    with pytest.raises(ArtifactError, match=f"perf{SUFFIX[predictor.kind]}.json") as err:
        Predictor.load(path)
    assert str(value) in str(err.value) and PREDICTOR_SCHEMA in str(err.value)


def test_load_refuses_missing_or_corrupt_header(tmp_path):
    with pytest.raises(ArtifactError, match="missing.joblib.json.*not found"):
        Predictor.load(tmp_path / "missing.joblib")
    (tmp_path / "bad.joblib.json").write_text("{not json")
    with pytest.raises(ArtifactError, match="bad.joblib.json.*not a predictor header"):
        Predictor.load(tmp_path / "bad.joblib")


@pytest.mark.parametrize("shape", [(4, 4), (4, 6), (5,)])
def test_wrong_width_names_the_expected_count(predictor, shape):
    X = np.zeros(shape)
    for call in (predictor.proba, predictor.predict, predictor.calibrated):
        with pytest.raises(ValueError, match="takes 5 features"):
            call(X)


def test_mlp_same_seed_same_predictions_without_dropout(data):
    X, y = data
    mlp = MLPParams(hidden=(16,), epochs=5, lr=1e-2, batch_size=32, dropout=0.0)
    a = fitted("mlp", X, y, seed=3, mlp=mlp).predict_proba(X)
    b = fitted("mlp", X, y, seed=3, mlp=mlp).predict_proba(X)
    c = fitted("mlp", X, y, seed=4, mlp=mlp).predict_proba(X)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4                        # the seed does matter


def test_mlp_same_seed_same_predictions_with_dropout(data):
    X, y = data
    a = fitted("mlp", X, y, seed=3).predict_proba(X)
    b = fitted("mlp", X, y, seed=3).predict_proba(X)
    np.testing.assert_array_equal(a, b)


def test_hgb_same_seed_same_predictions(data):
    X, y = data
    np.testing.assert_array_equal(fitted("hgb", X, y, seed=1).predict_proba(X),
                                  fitted("hgb", X, y, seed=1).predict_proba(X))


def test_mlp_fit_leaves_global_torch_rng_alone(data):
    X, y = data
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    fitted("mlp", X, y, mlp=MLPParams(hidden=(8,), epochs=1, dropout=0.0))
    torch.testing.assert_close(torch.rand(3), expected)


def test_make_model_kinds():
    assert isinstance(make_model("mlp", TreeModelParams(), MLPParams(hidden=(16, 8)), 0), TorchMLPClassifier)
    assert make_model("mlp", TreeModelParams(), MLPParams(hidden=(16, 8)), 0).hidden == (16, 8)
    hgb = make_model("hgb", TreeModelParams(max_iter=7), MLPParams(), 5)
    assert hgb.max_iter == 7 and hgb.random_state == 5
    with pytest.raises(ValueError, match="'hgb' or 'mlp'.*'svm'"):
        make_model("svm", TreeModelParams(), MLPParams(), 0)


# ------------------------------------------------------------------------------- calibration
def test_isotonic_values_at_knots_between_and_clipped():
    # PAVA on outcomes 1,0,0,1,1,1: the first three pool to 1/3, the last three stay 1.
    score = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    cal = Calibration.fit("isotonic", score, np.array([1, 0, 0, 1, 1, 1]))
    assert cal.method == "isotonic"
    np.testing.assert_allclose(cal(score), [1 / 3, 1 / 3, 1 / 3, 1, 1, 1])
    np.testing.assert_allclose(cal([0.35]), [2 / 3])           # linear between the knots 0.3 and 0.4
    np.testing.assert_allclose(cal([-5.0, 0.0, 0.9, 7.0]), [1 / 3, 1 / 3, 1, 1])   # clipped, not extrapolated
    assert all(isinstance(v, float) for v in cal.knots_x + cal.knots_y)           # plain numbers (JSON)


def test_sigmoid_is_a_monotone_probability():
    # Outcomes symmetric about 0.5 (o(s) = 1 − o(1 − s)) and not separable: the fit crosses 1/2 at 0.5.
    score = np.arange(0.05, 1.0, 0.1)
    outcome = np.array([0, 0, 0, 1, 0, 1, 0, 1, 1, 1])
    cal = Calibration.fit("sigmoid", score, outcome)
    assert cal.method == "sigmoid" and cal.a > 0
    assert cal(0.5) == pytest.approx(0.5, abs=1e-3)
    grid = np.linspace(-3, 4, 50)
    v = cal(grid)
    assert ((v > 0) & (v < 1)).all()
    assert (np.diff(v) > 0).all()
    np.testing.assert_allclose(v, 1 / (1 + np.exp(-(cal.a * grid + cal.b))))


def test_calibration_none_and_unknown():
    np.testing.assert_array_equal(Calibration()([0.2, 0.9]), [0.2, 0.9])
    with pytest.raises(ValueError, match="'isotonic' or 'sigmoid'.*'beta'"):
        Calibration.fit("beta", np.array([0.1, 0.9]), np.array([0, 1]))


def test_calibrated_applies_the_map_to_class_one(data, tmp_path):
    X, y = data
    yb = (y == 5).astype(int)
    model = fitted("hgb", X, yb)
    cal = Calibration.fit("isotonic", model.predict_proba(X)[:, 1], yb)
    pred = Predictor("hgb", model, FEATURES, [0, 1], cal)
    np.testing.assert_array_equal(pred.calibrated(X), cal(model.predict_proba(X)[:, 1]))
    loaded = Predictor.load(pred.save(tmp_path / "p.joblib"))
    np.testing.assert_array_equal(loaded.calibrated(X), pred.calibrated(X))

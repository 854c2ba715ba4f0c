"""ConfidNet: learns a true-class probability, is seeded, round-trips through a file, refuses bad input."""
import numpy as np
import pytest
import torch

from stages.predict.confidnet import ConfidNet, true_class_probability

SMALL = dict(hidden=(32,), epochs=30, lr=3e-3, batch_size=64)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One thread: bit-identical repeats, and no oversubscription on a small CI machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """6 features on unequal scales; TCP a smooth function of two of them (learnable, not linear)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 6)) * np.array([1.0, 100.0, 0.01, 1.0, 5.0, 1.0]) + 50.0
    z = 2.0 * (X[:, 0] - 50.0) - (X[:, 1] - 50.0) / 100.0 + np.sin(3.0 * (X[:, 3] - 50.0))
    return X, 1.0 / (1.0 + np.exp(-z))


@pytest.fixture(scope="module")
def data():
    X, tcp = synthetic(1000, 0)
    return X[:600], tcp[:600], X[600:], tcp[600:]


@pytest.fixture(scope="module")
def fitted(data):
    return ConfidNet(**SMALL, seed=0).fit(data[0], data[1])


def test_true_class_probability():
    np.testing.assert_allclose(true_class_probability([0.9, 0.2, 0.6], [1, 0, 0]), [0.9, 0.8, 0.4])
    np.testing.assert_allclose(true_class_probability([0.3], [True]), [0.3])
    with pytest.raises(ValueError, match="label must be bool or 0/1"):
        true_class_probability([0.9, 0.2], [1, 2])
    with pytest.raises(ValueError, match=r"p_positive must be probabilities in \[0, 1\]"):
        true_class_probability([1.5, 0.2], [1, 0])
    with pytest.raises(ValueError, match="p_positive has 1 values but correct has 2"):
        true_class_probability([0.5], [1, 0])


def test_learns_tcp_better_than_a_constant(data, fitted):
    _, tcp_train, X_test, tcp_test = data
    pred = fitted.predict(X_test)
    assert pred.shape == (400,) and pred.dtype == np.float64
    assert pred.min() >= 0.0 and pred.max() <= 1.0
    mse = np.mean((pred - tcp_test) ** 2)
    mse_const = np.mean((tcp_train.mean() - tcp_test) ** 2)
    assert mse < 0.25 * mse_const, (mse, mse_const)
    assert fitted.history_[-1] < 0.5 * fitted.history_[0]
    assert len(fitted.history_) == SMALL["epochs"]


def test_standardisation_is_fitted(data, fitted):
    X_train = data[0]
    np.testing.assert_allclose(fitted.mean_.numpy(), X_train.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(fitted.std_.numpy(), X_train.std(axis=0), rtol=1e-4)
    # A constant feature gets std 1, not a division by zero.
    X = np.c_[X_train[:50], np.full(50, 7.0)]
    net = ConfidNet(hidden=(8,), epochs=1).fit(X, data[1][:50])
    assert net.std_[-1].item() == 1.0 and np.isfinite(net.predict(X)).all()


def test_seeded_and_leaves_the_global_rng_alone(data, fitted):
    X, tcp, X_test, _ = data
    state = torch.get_rng_state()
    again = ConfidNet(**SMALL, seed=0).fit(X, tcp)
    assert torch.equal(torch.get_rng_state(), state)
    np.testing.assert_array_equal(again.predict(X_test), fitted.predict(X_test))
    other = ConfidNet(**SMALL, seed=1).fit(X, tcp).predict(X_test)
    assert np.abs(other - fitted.predict(X_test)).max() > 1e-4


def test_save_load_round_trip(tmp_path, data, fitted):
    X_test = data[2]
    path = fitted.save(tmp_path / "confidnet.pt")
    loaded = ConfidNet.load(path)
    np.testing.assert_array_equal(loaded.predict(X_test), fitted.predict(X_test))
    assert loaded.get_params() == fitted.get_params()
    assert loaded.n_features_in_ == 6
    # The state is plain data and tensors, so it also round-trips in memory.
    np.testing.assert_array_equal(ConfidNet.from_state(fitted.to_state()).predict(X_test[:5]),
                                  fitted.predict(X_test[:5]))


def test_bad_input_is_named(data, fitted):
    X, tcp = data[0][:20], data[1][:20]
    with pytest.raises(ValueError, match="X has 5 features, but ConfidNet was fitted with 6"):
        fitted.predict(X[:, :5])
    with pytest.raises(ValueError, match="Input X contains NaN"):
        fitted.predict(np.where(np.eye(20, 6, dtype=bool), np.nan, X))
    with pytest.raises(ValueError, match=r"tcp must be probabilities in \[0, 1\]"):
        ConfidNet(epochs=1).fit(X, np.r_[tcp[:-1], 1.2])
    with pytest.raises(ValueError, match="tcp must be finite"):
        ConfidNet(epochs=1).fit(X, np.r_[tcp[:-1], np.nan])
    with pytest.raises(ValueError, match="inconsistent numbers of samples"):
        ConfidNet(epochs=1).fit(X, tcp[:-1])
    with pytest.raises(ValueError, match="hidden must be"):
        ConfidNet(hidden=(0,)).fit(X, tcp)
    with pytest.raises(ValueError, match="epochs must be"):
        ConfidNet(epochs=0).fit(X, tcp)

"""The predictors' feature matrices: names and order per feature set, checks of the inputs, and the
similarity features' exact values."""
import numpy as np
import pytest

from stages.predict.obstacles import features as feat

TOPICS = np.array([[0.7, 0.2, 0.1],
                   [0.1, 0.8, 0.1],
                   [0.3, 0.3, 0.4]])
P = np.array([0.1, 0.5, 0.9])


def test_feature_names_per_set():
    assert feat.topic_names(3) == ["topic_00", "topic_01", "topic_02"]
    assert feat.topic_names(12)[-1] == "topic_11"
    assert feat.feature_names("topics", 3) == ["topic_00", "topic_01", "topic_02"]
    assert feat.feature_names("topics_p_blocked", 3) == ["topic_00", "topic_01", "topic_02", "p_blocked"]
    assert feat.feature_names("topics_p_blocked_similarity", 2) == [
        "topic_00", "topic_01", "p_blocked", "log1p_similar_count", "historical_accuracy", "has_similar"]
    with pytest.raises(ValueError, match="feature set must be one of.*'topics_plus'"):
        feat.feature_names("topics_plus", 3)


@pytest.mark.parametrize("feature_set", feat.FEATURE_SETS)
def test_build_matches_the_names(feature_set):
    X = feat.build(feature_set, TOPICS, P, [0, 3, 2], [0.8, 0.6, 0.9], 0.75, n_topics=3,
                   familiarity=[-0.1, -3.0, -9.5], knn=[-0.01, -0.2, -1.5])
    assert X.shape == (3, len(feat.feature_names(feature_set, 3)))
    np.testing.assert_array_equal(X[:, :3], TOPICS)                      # topics first, unchanged
    if feature_set != "topics":
        np.testing.assert_array_equal(X[:, 3], P)                        # then p_blocked
    if feature_set == "topics_p_blocked_familiarity":
        np.testing.assert_array_equal(X[:, 4], [-0.1, -3.0, -9.5])       # then the familiarity score
    if feature_set == "topics_p_blocked_knn":
        np.testing.assert_array_equal(X[:, 4], [-0.01, -0.2, -1.5])      # ... or the deep-KNN score
        assert feat.feature_names(feature_set, 3)[-1] == "knn"


def test_familiarity_features_need_finite_scores():
    with pytest.raises(ValueError, match="needs the familiarity score"):
        feat.build("topics_p_blocked_familiarity", TOPICS, P)
    with pytest.raises(ValueError, match="familiarity must be 3 finite scores"):
        feat.build("topics_p_blocked_familiarity", TOPICS, P, familiarity=[0.0, np.nan, 1.0])
    with pytest.raises(ValueError, match="needs the knn score"):
        feat.build("topics_p_blocked_knn", TOPICS, P, familiarity=[0.0, -1.0, -2.0])
    with pytest.raises(ValueError, match="knn must be 3 finite scores, got 2"):
        feat.build("topics_p_blocked_knn", TOPICS, P, knn=[-0.1, -0.2])


def test_build_one_frame_from_a_vector():
    X = feat.build("topics_p_blocked", TOPICS[0], 0.25, n_topics=3)
    np.testing.assert_array_equal(X, [[0.7, 0.2, 0.1, 0.25]])


def test_wrong_topic_length_blames_the_encoder():
    with pytest.raises(ValueError, match=r"length 3.*fitted on 4 topics.*encoder"):
        feat.build("topics", TOPICS, n_topics=4)


@pytest.mark.parametrize("bad", [[0.1, 1.2, 0.5], [-0.1, 0.5, 0.5], [0.1, np.nan, 0.5], [0.1, 0.5]])
def test_p_blocked_must_be_one_probability_per_frame(bad):
    with pytest.raises(ValueError, match=r"p_blocked must be 3 probabilities in \[0, 1\]"):
        feat.build("topics_p_blocked", TOPICS, bad)


def test_inputs_that_are_refused():
    with pytest.raises(ValueError, match="needs p_blocked"):
        feat.build("topics_p_blocked", TOPICS)
    with pytest.raises(ValueError, match="NaN or infinite"):
        feat.build("topics", [[0.5, np.inf, 0.0]])
    with pytest.raises(ValueError, match="need similar_count and prior_accuracy"):
        feat.build("topics_p_blocked_similarity", TOPICS, P, [1, 2, 3], [0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="counts ≥ 0"):
        feat.build("topics_p_blocked_similarity", TOPICS, P, [1, -2, 3], [0.5, 0.5, 0.5], 0.7)
    with pytest.raises(ValueError, match="must be 3 values"):
        feat.build("topics_p_blocked_similarity", TOPICS, P, [1, 2, 3], [0.5, 0.5], 0.7)
    with pytest.raises(ValueError, match="feature set must be one of"):
        feat.build("topic", TOPICS)


def test_similarity_features_exact():
    # Row 0: nothing similar (its 0.8 is ignored) -> prior 0.75, flag 0.
    # Row 1: 3 similar at 60 % -> log(4), 0.6, flag 1.
    # Row 2: 2 similar but no accuracy (NaN) -> prior 0.75, flag 0.
    X = feat.build("topics_p_blocked_similarity", TOPICS, P, [0, 3, 2], [0.8, 0.6, np.nan], 0.75, n_topics=3)
    np.testing.assert_allclose(X[:, 4], [0.0, np.log(4.0), np.log(3.0)])
    np.testing.assert_array_equal(X[:, 5], [0.75, 0.6, 0.75])
    np.testing.assert_array_equal(X[:, 6], [0.0, 1.0, 0.0])
    assert np.isfinite(X).all()


def test_similarity_without_historical_accuracy_uses_the_prior():
    X = feat.build("topics_p_blocked_similarity", TOPICS, P, [5, 0, 1], None, 0.42)
    np.testing.assert_allclose(X[:, 4], np.log1p([5, 0, 1]))
    np.testing.assert_array_equal(X[:, 5], [0.42, 0.42, 0.42])
    np.testing.assert_array_equal(X[:, 6], [0.0, 0.0, 0.0])

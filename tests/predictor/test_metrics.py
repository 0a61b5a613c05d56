"""The paper's metrics against direct computations."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.errors import ShapeError
from predictor.metrics import accuracy, confusion_matrix, mse_cm2, per_class_accuracy, running_mean


def test_mse_cm2_equals_a_direct_loop():
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(7, 10, 3)) * 0.05
    true = rng.normal(size=(7, 10, 3)) * 0.05
    total = 0.0
    for i in range(7):  # the paper's Eq. 9 per window, then the mean over windows
        per_window = 0.0
        for t in range(10):
            dx, dy, dz = (true[i, t] - pred[i, t]) * 100.0
            per_window += dx * dx + dy * dy + dz * dz
        total += per_window / 10
    assert mse_cm2(pred, true) == pytest.approx(total / 7, rel=1e-12)


def test_mse_of_a_constant_one_centimetre_offset_is_one():
    true = np.zeros((3, 4, 3))
    assert mse_cm2(true + np.array([0.01, 0.0, 0.0]), true) == pytest.approx(1.0)


@pytest.mark.parametrize("pred, true", [(np.zeros((2, 3, 3)), np.zeros((2, 4, 3))), (np.zeros((2, 3)), np.zeros((2, 3)))])
def test_mse_shape_errors(pred, true):
    with pytest.raises(ShapeError, match=r"must both be \(N, H, 3\) metres"):
        mse_cm2(pred, true)


def test_mse_of_no_windows_is_nan():
    assert np.isnan(mse_cm2(np.zeros((0, 2, 3)), np.zeros((0, 2, 3))))


def test_accuracy_confusion_and_per_class():
    pred = np.array([0, 1, 1, 2, 0])
    true = np.array([0, 1, 2, 2, 1])
    assert accuracy(pred, true) == pytest.approx(3 / 5)
    cm = confusion_matrix(pred, true, 4)
    assert cm.tolist() == [[1, 0, 0, 0], [1, 1, 0, 0], [0, 1, 1, 0], [0, 0, 0, 0]]
    rec = per_class_accuracy(cm)
    assert rec[:3].tolist() == [1.0, 0.5, 0.5] and np.isnan(rec[3])
    with pytest.raises(ShapeError, match=r"must both be \(N,\)"):
        accuracy(pred, true[:3])
    with pytest.raises(ShapeError, match=r"must both be \(N,\)"):
        confusion_matrix(pred, true[:3], 4)


def test_running_mean_against_a_loop():
    from predictor.metrics import running_mean

    values = np.arange(1.0, 8.0) ** 2
    expected = [values[max(0, i - 2) : i + 1].mean() for i in range(len(values))]
    np.testing.assert_allclose(running_mean(values, 3), expected)
    assert running_mean([], 5).shape == (0,)


def test_mse_refuses_points_that_are_not_3d():
    with pytest.raises(ShapeError, match=r"must both be \(N, H, 3\) metres"):
        mse_cm2(np.zeros((2, 3, 2)), np.zeros((2, 3, 2)))


def test_accuracy_refuses_labels_that_are_not_1d():
    with pytest.raises(ShapeError, match=r"must both be \(N,\)"):
        accuracy(np.eye(3), np.eye(3)[::-1])  # one-hot rows: not class indices


def test_running_mean_of_a_window_below_one_is_the_values():
    np.testing.assert_array_equal(running_mean([1.0, 3.0, 5.0], 0), [1.0, 3.0, 5.0])

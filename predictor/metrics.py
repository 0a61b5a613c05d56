"""The paper's metrics: intention accuracy and trajectory MSE in cm^2 (Sec. IV-A, Eq. 9)."""

from __future__ import annotations

import numpy as np

from .errors import ShapeError

__all__ = ["accuracy", "confusion_matrix", "mse_cm2", "per_class_accuracy", "per_window_sq_error_cm2", "running_mean"]

CM_PER_M = 100.0


def per_window_sq_error_cm2(pred_m, true_m) -> np.ndarray:
    r"""Each window's :math:`\frac1H\sum_t \lVert y_t-\hat y_t\rVert^2` in cm^2: (N, H, 3) m -> (N,)."""
    pred = np.asarray(pred_m, dtype=np.float64)
    true = np.asarray(true_m, dtype=np.float64)
    if pred.shape != true.shape or pred.ndim != 3 or pred.shape[-1] != 3:
        raise ShapeError(f"predicted and true trajectories must both be (N, H, 3) metres; got {pred.shape} "
                         f"and {true.shape}")
    return (((pred - true) * CM_PER_M) ** 2).sum(-1).mean(-1)


def mse_cm2(pred_m, true_m) -> float:
    r"""MSE of the paper in cm^2: mean over windows of :math:`\frac1H\sum_{t} \lVert y_t-\hat y_t\rVert^2`.

    Parameters
    ----------
    pred_m, true_m : array-like, shape (N, H, 3)
        Predicted and observed future positions, metres.

    Returns
    -------
    float
        NaN when N = 0.
    """
    errors = per_window_sq_error_cm2(pred_m, true_m)
    return float(errors.mean()) if errors.size else float("nan")


def accuracy(pred_labels, true_labels) -> float:
    """Fraction of equal entries of two (N,) label arrays; NaN for N = 0."""
    pred, true = np.asarray(pred_labels), np.asarray(true_labels)
    if pred.shape != true.shape or pred.ndim != 1:
        raise ShapeError(f"predicted and true labels must both be (N,); got {pred.shape} and {true.shape}")
    return float((pred == true).mean()) if true.size else float("nan")


def confusion_matrix(pred_labels, true_labels, num_classes: int) -> np.ndarray:
    """Counts (K, K): row = true class, column = predicted class."""
    pred, true = np.asarray(pred_labels, dtype=np.int64), np.asarray(true_labels, dtype=np.int64)
    if pred.shape != true.shape or pred.ndim != 1:
        raise ShapeError(f"predicted and true labels must both be (N,); got {pred.shape} and {true.shape}")
    out = np.zeros((num_classes, num_classes), dtype=np.int64)
    np.add.at(out, (true, pred), 1)
    return out


def per_class_accuracy(confusion: np.ndarray) -> np.ndarray:
    """Recall of each true class (NaN for a class with no windows): (K, K) -> (K,)."""
    totals = confusion.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(totals > 0, np.diag(confusion) / np.maximum(totals, 1), np.nan)


def running_mean(values, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start), same length as ``values``."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return np.zeros(0)
    w = max(1, min(int(window), values.size))
    c = np.cumsum(np.concatenate([[0.0], values]))
    stop = np.arange(1, values.size + 1)
    start = np.maximum(0, stop - w)
    return (c[stop] - c[start]) / (stop - start)

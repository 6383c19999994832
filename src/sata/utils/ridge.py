"""Ridge regression on standardised features, and its k-fold cross-validated errors (the linear probes and the
observed experts' estimators)."""

from __future__ import annotations

import numpy as np


def fit_ridge(X: np.ndarray, Y: np.ndarray, ridge: float, std_floor: float = 1e-6):
    """(N, F), (N, T) -> (mean (F,), std (F,), W (F + 1, T)): ``Y ~ [(X - mean) / std, 1] @ W`` with an L2 penalty
    of ``ridge * N`` on every weight (the bias too). ``std_floor`` is added to each feature's std (constant
    features then get no weight)."""
    mean, std = X.mean(0), X.std(0) + std_floor
    A = np.c_[(X - mean) / std, np.ones(len(X))]  # (N, F + 1)
    W = np.linalg.solve(A.T @ A + ridge * len(A) * np.eye(A.shape[1]), A.T @ Y)  # (F + 1, T)
    return mean, std, W


def predict_ridge(X: np.ndarray, mean: np.ndarray, std: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(N, F) or (F,) -> (N, T) or (T,)."""
    X = (np.asarray(X) - mean) / std
    return np.concatenate([X, np.ones((*X.shape[:-1], 1))], axis=-1) @ W


def cross_validated_errors(X: np.ndarray, Y: np.ndarray, ridge: float, folds: int = 5, **kw) -> np.ndarray:
    """(N, T) held-out errors (prediction - target) of ``fit_ridge``, folds drawn by a fixed permutation; rows in
    permuted order."""
    order = np.random.default_rng(0).permutation(len(X))
    errors = []
    for test in np.array_split(order, folds):
        fit = fit_ridge(np.delete(X, test, 0), np.delete(Y, test, 0), ridge, **kw)
        errors.append(predict_ridge(X[test], *fit) - Y[test])
    return np.vstack(errors)

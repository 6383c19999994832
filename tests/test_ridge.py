"""sata.utils.ridge against an independent reference: numpy's least squares on the same standardised design."""

import numpy as np

from sata.utils.ridge import cross_validated_errors, fit_ridge, predict_ridge


def test_fit_ridge_matches_least_squares_and_recovers_a_linear_map():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 5)) * [1, 10, 0.1, 3, 2] + [0, 5, -1, 0, 2]
    W_true = rng.normal(size=(5, 2))
    Y = X @ W_true + [0.5, -2.0]
    mean, std, W = fit_ridge(X, Y, ridge=0.0, std_floor=0.0)
    A = np.c_[(X - mean) / std, np.ones(len(X))]
    np.testing.assert_allclose(W, np.linalg.lstsq(A, Y, rcond=None)[0], atol=1e-9)
    np.testing.assert_allclose(predict_ridge(X, mean, std, W), Y, atol=1e-9)
    np.testing.assert_allclose(predict_ridge(X[3], mean, std, W), Y[3], atol=1e-9)  # one row
    # A noiseless linear map is predicted on held-out rows; pure noise is not (errors of the targets' size).
    assert np.abs(cross_validated_errors(X, Y, ridge=1e-9)).max() < 1e-5
    noise = rng.normal(size=(200, 1))
    assert np.sqrt((cross_validated_errors(X, noise, ridge=1e-3) ** 2).mean()) > 0.9 * noise.std()
    # The penalty shrinks the weights.
    assert np.abs(fit_ridge(X, Y, ridge=10.0)[2][:-1]).sum() < np.abs(W[:-1]).sum()

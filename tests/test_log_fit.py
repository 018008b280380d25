"""Thermal replay (core.log_fit): loss scales fitted to a log's temperatures."""

from __future__ import annotations

import numpy as np
import pytest

from lap_planner.core import log_fit as lf
from lap_planner.core.errors import ConfigError
from lap_planner.core.params import NODE_NAMES

TRUE = np.array([1.0, 1.1, 0.9, 1.05, 1.0, 1.15])


def _telemetry(cfg, seconds=600.0, rate_hz=1.0, noise=0.05, seed=4):
    """A made-up but plausible duty cycle: speed and force swinging like laps, the
    temperatures of the model with losses scaled by TRUE, plus sensor noise."""
    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    v = 55.0 + 25.0 * np.sin(2 * np.pi * t / 40.0)
    force = 2000.0 * np.sin(2 * np.pi * t / 13.0) + 1000.0      # up to 120 kW per motor
    gamma = np.full(t.size, 4.0)
    zero = lf.Telemetry(t_s=t, omega_radps=np.zeros(t.size), p_m_W=np.zeros(t.size),
                        theta_degC=np.full((6, t.size), cfg.thermal.coolant_temperature_degC))
    tel = lf.telemetry(cfg, t, zero.theta_degC, t, v, t, force, gamma)
    truth = lf.simulate(cfg.thermal, tel, TRUE)
    rng = np.random.default_rng(seed)
    return lf.Telemetry(t_s=t, omega_radps=tel.omega_radps, p_m_W=tel.p_m_W,
                        theta_degC=truth + noise * rng.standard_normal(truth.shape))


@pytest.mark.slow
def test_the_scales_a_log_was_made_with_are_found_within_their_uncertainty(cfg):
    """Ten minutes of 1 Hz temperatures with 0.05 degC of noise: every scale within 1 % and
    within 6 of its own standard deviations (white sensor noise; the finite-difference
    Jacobian of a fixed-iteration Newton step leaves a little bias), the
    fit's residual at the noise, the identified model's (alpha = 1) far above it."""
    tel = _telemetry(cfg)
    fit = lf.fit_loss_scales(cfg.thermal, tel)
    z = np.abs(fit.scale - TRUE) / np.maximum(fit.scale_sd, 1e-12)
    np.testing.assert_allclose(fit.scale, TRUE, rtol=0.01)
    assert np.all(z < 6.0), dict(zip(NODE_NAMES, z))
    assert np.all(fit.rmse_degC < 0.08) and np.max(fit.rmse_identified_degC) > 1.0
    d = fit.as_dict()
    assert set(d["loss_scale"]) == set(NODE_NAMES) and d["samples"] == tel.t_s.size


@pytest.mark.slow
def test_missing_samples_are_skipped_and_short_logs_refused(cfg):
    tel = _telemetry(cfg, seconds=300.0)
    theta = tel.theta_degC.copy()
    theta[2, ::3] = np.nan                                     # a node that drops samples
    fit = lf.fit_loss_scales(cfg.thermal, lf.Telemetry(tel.t_s, tel.omega_radps, tel.p_m_W,
                                                       theta))
    assert np.all(np.isfinite(fit.scale)) and abs(fit.scale[5] - TRUE[5]) < 0.02
    with pytest.raises(ConfigError, match="at least 20"):
        lf.telemetry(cfg, tel.t_s[:5], theta[:, :5], tel.t_s, np.ones(tel.t_s.size),
                     tel.t_s, np.ones(tel.t_s.size), np.ones(tel.t_s.size))


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_the_fit_uncertainty_counts_residuals_correlated_in_time(rho):
    """The mean of an AR(1) series (one parameter, a constant regressor): its variance is
    sigma^2 / N (1 + rho) / (1 - rho) for large N, 19 times the white-noise figure at rho =
    0.9. The Newey-West covariance finds it within 25 % (Bartlett's weights and one
    realisation leave it a little low); sigma^2 (J^T J)^-1 would say 1 / 19 of it."""
    rng = np.random.default_rng(7)
    n, sigma = 40000, 1.0
    e = rng.standard_normal(n) * sigma * np.sqrt(1 - rho ** 2)
    r = np.empty(n)
    r[0] = rng.standard_normal() * sigma
    for k in range(1, n):
        r[k] = rho * r[k - 1] + e[k]
    r -= r.mean()                                      # the residuals at the fitted mean
    cov = lf.hac_covariance(np.ones((n, 1)), r, np.ones((1, n), bool), np.arange(n) * 1.0)
    expected = sigma ** 2 / n * (1 + rho) / (1 - rho)
    assert 0.75 < cov[0, 0] / expected < 1.25, cov[0, 0] / expected

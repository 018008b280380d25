"""The online loss estimator (core.estimation): it finds a loss the identification never saw,
and bad sensor data does not corrupt it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lap_planner.core.estimation import LossEstimator
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import NODE_NAMES

TRUE_SCALE = np.array([1.0, 1.0, 1.15, 1.0, 1.0, 1.15])    # magnets and end-windings hotter


def _inputs(t):
    """A duty cycle of motor speed [rad/s] and power per motor [W] that keeps changing."""
    return 600.0 + 350.0 * math.sin(t / 7.0), 55e3 + 50e3 * math.sin(t / 3.1)


def _run(th, seconds, dt=0.1, noise=0.1, seed=0, corrupt=lambda k, node, value: value,
         estimator=None):
    """The network with TRUE_SCALE losses as the plant, measured at 10 Hz with noise; the
    estimator fed the same inputs. Returns the estimator and what it refused."""
    rng = np.random.default_rng(seed)
    est = estimator or LossEstimator(th)
    net = tn.network(th)
    theta = np.full(6, th.coolant_temperature_degC)
    a_step, m_step = tn.step_matrices(th, dt)
    refused = []
    for k in range(int(seconds / dt)):
        t = k * dt
        w, p = _inputs(t)
        coef = tn.loss_polynomial(th, np.array([w]), np.array([p]))
        loss = TRUE_SCALE * tn.polynomial_losses(coef[:, :, 0], theta)[0]
        theta = a_step @ theta + m_step @ (loss + net.coolant_W)
        est.predict(t + dt, w, p)
        for i, node in enumerate(NODE_NAMES):
            value = corrupt(k, node, theta[i] + noise * rng.standard_normal())
            why = est.observe(node, value, noise ** 2)
            if why:
                refused.append((k, why))
    return est, refused


def test_estimator_finds_the_hotter_losses(cfg):
    est, refused = _run(cfg.thermal, 600.0)
    scale, sd = est.scale, est.scale_sd
    assert scale[2] == pytest.approx(1.15, rel=0.03) and scale[5] == pytest.approx(1.15,
                                                                                 rel=0.03)
    for i in (3, 4):                                   # well-excited nodes stay at 1
        assert scale[i] == pytest.approx(1.0, abs=0.03)
    # what it found, it is sure of, as far as a scale that may move (the random walk) allows:
    # 0.043 / 0.018 here with the default 2e-5 per s, 0.022 / 0.008 with 1e-6
    assert sd[2] < 0.05 and sd[5] < 0.025
    assert np.all(sd < est.initial_scale_sd)           # and it learnt about every node
    assert len(refused) < 10                           # noise alone is (almost) never gated
    assert set(est.summary()) == {f"loss_scale{x}_{n}" for x in ("", "_sd")
                                  for n in NODE_NAMES}


def test_spikes_nan_and_a_stuck_sensor_do_not_corrupt_the_estimate(cfg):
    clean, _ = _run(cfg.thermal, 400.0)
    stuck_at = {}

    def corrupt(k, node, value):
        if node == "ew" and k % 97 == 0:
            return value + 40.0                         # spikes
        if node == "pm" and k % 53 == 0:
            return math.nan
        if node == "wd" and k >= 2000:                  # stuck from t = 200 s on
            return stuck_at.setdefault("wd", value)
        return value

    dirty, refused = _run(cfg.thermal, 400.0, corrupt=corrupt)
    whys = " ".join(w for _, w in refused)
    assert "ew: spike rejected" in whys and "pm: not finite" in whys
    assert "wd: sensor stuck" in whys
    np.testing.assert_allclose(dirty.scale, clean.scale, atol=0.03)
    assert dirty.scale[5] == pytest.approx(1.15, rel=0.03)


def test_freeze_keeps_the_scales_and_reset_forgets_them(cfg):
    est, _ = _run(cfg.thermal, 300.0)
    learnt = est.scale
    est.frozen = True
    est, _ = _run(cfg.thermal, 100.0, estimator=est, seed=3)
    np.testing.assert_array_equal(est.scale, learnt)
    est.reset()
    np.testing.assert_array_equal(est.scale, np.ones(6))
    assert np.all(est.scale_sd == pytest.approx(est.initial_scale_sd))


def test_margins_shrink_with_what_was_learnt_and_replans_use_the_correction(cfg):
    from lap_planner.core.receding import corrected
    from lap_planner.core.signals import VehicleState
    est = LossEstimator(cfg.thermal)
    configured = np.array([2.0, 2.0, 2.0, 2.0, 2.0, 10.0])
    np.testing.assert_array_equal(est.margins_degC(configured, 0.5), configured)  # knows 0
    est, _ = _run(cfg.thermal, 600.0, estimator=est)
    m = est.margins_degC(configured, 0.5)
    assert np.all(m >= 0.5) and np.all(m <= configured) and m[5] < 1.0   # ew: well learnt
    state = VehicleState(s_m=0.0, v_mps=50.0, theta_degC=np.full(6, 80.0), energy_J=1e7,
                         loss_scale=tuple(est.scale), margin_degC=tuple(m))
    c = corrected(cfg, state)
    for i, n in enumerate(NODE_NAMES):
        np.testing.assert_allclose(c.thermal.losses.matrices(n),
                                   est.scale[i] * cfg.thermal.losses.matrices(n))
    np.testing.assert_allclose(tn.margins_degC(c.thermal), m)
    assert corrected(cfg, VehicleState(0.0, 50.0, np.full(6, 80.0), 1e7)) is cfg

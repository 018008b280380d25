"""Thermal replay: the planner's model fitted to a race's own telemetry (pure core).

A team has no loss measurements from its car, only what the race log holds: the node
temperatures, the speed and the setpoints. What can be identified from them is what the
online estimator (``core.estimation``) learns while racing: a scale alpha_i per node on the
identified losses (16), with the network kept. Here the whole log is fitted at once, offline:

    minimise over alpha   sum_k sum_i (theta_i(t_k; alpha) - measured_i(t_k))^2

with theta(t; alpha) the network (``models.thermal.simulate``) along the log's inputs from
its first measured temperatures, the losses alpha_i P_i (omega_m, P_m, theta_i); the inputs
are held between samples (the speed measured last, the force and ratio commanded last). A
nonlinear least-squares problem in six unknowns (scipy's trust-region reflective, within the
estimator's ``SCALE_RANGE``); its uncertainty is the least-squares covariance
(J^T J)^-1 S (J^T J)^-1 with S the Newey-West (Bartlett) estimate of the scores' covariance,
g_k = sum_i J_ik r_ik per sample k, over lags up to ``HAC_BANDWIDTH_S``. The residuals are
not white: the network's error at one sample is most of its error at the next (lag-1
autocorrelation 0.999 at 10 Hz on a race log), and sigma^2 (J^T J)^-1, which counts every
sample as new, put the end-windings' scale at +- 0.0004 on the hotter plant's 2-lap log
(tests/test_ros.py), whose two laps fitted alone give 1.079 and 1.133; Newey-West says
+- 0.0096. The scale that fits is not one number: it moves with the duty (the identified
loss is a fit), and what the fit reports is the scale over the whole log.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from lap_planner.core.errors import ConfigError
from lap_planner.core.estimation import SCALE_RANGE
from lap_planner.core.models import thermal as tn
from lap_planner.core.models.motor import wheel_ratio
from lap_planner.core.params import NODE_NAMES, Config, ThermalParams

MIN_SAMPLES = 20          # fewer temperature samples than this identify nothing
HAC_BANDWIDTH_S = 60.0    # the residuals' memory: the slow nodes' time constants, 50 s


@dataclass(frozen=True)
class Telemetry:
    """A race's thermal telemetry on one time grid: t_s (K,) [s], motor speed (K,) [rad/s],
    mechanical power per motor P_m (K,) [W], measured node temperatures (6, K) [degC]."""

    t_s: np.ndarray
    omega_radps: np.ndarray
    p_m_W: np.ndarray
    theta_degC: np.ndarray


def telemetry(cfg: Config, t_temp_s, theta_degC, t_speed_s, v_mps, t_setpoint_s, force_N,
              gamma) -> Telemetry:
    """The log's series on the temperatures' time grid (each input the last one received
    before a sample): speed [m/s], commanded motor force of all motors [N] and ratio."""
    t = np.asarray(t_temp_s, dtype=float)
    if t.size < MIN_SAMPLES or np.size(t_speed_s) == 0 or np.size(t_setpoint_s) == 0:
        raise ConfigError(f"the log has {t.size} temperature samples, {np.size(t_speed_s)} "
                         f"positions and {np.size(t_setpoint_s)} setpoints; allowed: at least "
                         f"{MIN_SAMPLES} temperature samples with positions and setpoints")

    def last(ts, x):
        i = np.clip(np.searchsorted(np.asarray(ts, dtype=float), t, side="right") - 1, 0, None)
        return np.asarray(x, dtype=float)[i]

    v, f, g = last(t_speed_s, v_mps), last(t_setpoint_s, force_N), last(t_setpoint_s, gamma)
    return Telemetry(t_s=t, omega_radps=np.asarray(wheel_ratio(cfg, g)) * v,
                     p_m_W=f * v / cfg.motor.count,
                     theta_degC=np.asarray(theta_degC, dtype=float))


def simulate(th: ThermalParams, tel: Telemetry, scale) -> np.ndarray:
    """The network with scaled losses along the telemetry from its first measured
    temperatures [degC], (6, K) (``models.thermal.simulate_in_time``)."""
    return tn.simulate_in_time(dataclasses.replace(th, losses=th.losses.scaled(scale)),
                               tel.t_s, tel.omega_radps, tel.p_m_W, tel.theta_degC[:, 0])


@dataclass(frozen=True)
class LogFit:
    scale: np.ndarray              # alpha_i (6,)
    scale_sd: np.ndarray           # its standard deviation (6,)
    rmse_degC: np.ndarray          # per node, fitted model against the log (6,)
    rmse_identified_degC: np.ndarray   # per node, the identified model (alpha = 1)
    samples: int
    duration_s: float

    def as_dict(self) -> dict:
        return {"loss_scale": dict(zip(NODE_NAMES, map(float, self.scale))),
                "loss_scale_sd": dict(zip(NODE_NAMES, map(float, self.scale_sd))),
                "temperature_rmse_per_node_degC": dict(zip(NODE_NAMES,
                                                           map(float, self.rmse_degC))),
                "temperature_rmse_identified_per_node_degC": dict(zip(
                    NODE_NAMES, map(float, self.rmse_identified_degC))),
                "samples": self.samples, "duration_s": self.duration_s}


def hac_covariance(jac: np.ndarray, resid: np.ndarray, ok: np.ndarray,
                   t_s: np.ndarray) -> np.ndarray:
    """The parameters' covariance (p, p) of a least-squares fit whose residuals ``resid``
    (M,) with Jacobian ``jac`` (M, p) are the entries ``ok`` (nodes, K) of a series on the
    time grid ``t_s`` (K,) [s], correlated in time (module docstring)."""
    _, k = np.nonzero(ok)
    score = np.zeros((ok.shape[1], jac.shape[1]))
    np.add.at(score, k, jac * resid[:, None])
    step = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    lags = int(min(score.shape[0] - 1, max(0, round(HAC_BANDWIDTH_S / max(step, 1e-9)))))
    s = score.T @ score
    for lag in range(1, lags + 1):
        g = score[lag:].T @ score[:-lag]
        s += (1.0 - lag / (lags + 1.0)) * (g + g.T)
    h = np.linalg.pinv(jac.T @ jac)
    return h @ s @ h


def fit_loss_scales(th: ThermalParams, tel: Telemetry) -> LogFit:
    """alpha (6,) by least squares on the temperatures of the whole log, and its sd."""
    meas = tel.theta_degC
    ok = np.isfinite(meas)
    if ok.sum() < MIN_SAMPLES:
        raise ConfigError(f"the log has {int(ok.sum())} finite temperatures; allowed: at least "
                         f"{MIN_SAMPLES}")
    start = np.where(np.isfinite(meas[:, 0]), meas[:, 0], th.coolant_temperature_degC)
    tel = dataclasses.replace(tel, theta_degC=np.where(ok, meas, 0.0))
    tel.theta_degC[:, 0] = start

    def residual(z):
        return (simulate(th, tel, np.exp(z)) - tel.theta_degC)[ok]

    lo, hi = np.log(SCALE_RANGE)
    sol = least_squares(residual, np.zeros(6), bounds=(np.full(6, lo), np.full(6, hi)),
                        method="trf", x_scale=0.1, max_nfev=60)
    scale = np.exp(sol.x)
    sd = scale * np.sqrt(np.maximum(np.diag(hac_covariance(sol.jac, sol.fun, ok, tel.t_s)),
                                    0.0))                       # d alpha = alpha d z

    def rmse(err):
        return np.array([np.sqrt(np.mean(err[i][ok[i]] ** 2)) if ok[i].any() else np.nan
                         for i in range(6)])

    fitted = simulate(th, tel, scale) - tel.theta_degC
    identified = simulate(th, tel, np.ones(6)) - tel.theta_degC
    return LogFit(scale=scale, scale_sd=sd, rmse_degC=rmse(fitted),
                  rmse_identified_degC=rmse(identified), samples=int(tel.t_s.size),
                  duration_s=float(tel.t_s[-1] - tel.t_s[0]))

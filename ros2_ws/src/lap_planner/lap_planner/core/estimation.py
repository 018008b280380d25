"""Online estimation of the plant-model mismatch of the motor's thermal network (pure core).

An extended Kalman filter on the network of ``models.thermal`` in time, with twelve states:
the six node temperatures theta [degC] and a loss scale alpha_i per node, so that the node
losses are alpha_i P_i(omega_m, P_m, theta) with P_i the identified model (16):

    theta+ = A theta + M (alpha * P(theta) + b)        (the trapezoidal step of duration dt)
    alpha+ = alpha                                      (a random walk: process noise only)

Why loss scales: the model's structure (the network) is the thesis' and identified well (sub-
degree residuals except at the end-windings), while what the identification cannot see is a
loss that differs from its fit (hotter copper, another duty cycle, ``plant.loss_scale``); a
scale per node keeps the corrected model convex in Problem 3 (alpha_i Q_i stays PSD) and
means the same thing in every place the losses are used. The inputs between measurements are
the planner's own: the speed measured last and the motor force and ratio it commanded.

The scale that fits is not one number: the identified loss is a fit, and the plant's loss
over it changes with the duty. The random walk's variance (``planner.
estimator_scale_noise_per_s``, 2e-5 per s) says how fast: with 1e-6 the end-windings' scale
of the hotter plant's race (tests/test_ros.py) went from 1.09 to 1.17 within a lap while the
filter reported +- 0.007-0.010 of it (the offline fit of the same log then lay 6.5 of those
sds away); with 2e-5 it reports +- 0.014 and ends at 1.14 (the plant's losses are 1.15
times its own).

Every measurement is one node's temperature (a scalar update). Bad data must not corrupt the
estimate: a non-finite value is refused, an innovation beyond ``gate_sigma`` standard
deviations is rejected as a spike (``REANCHOR_AFTER`` rejections in a row re-anchor the node at
the measurement instead: a filter locked out by a bad start), a value exactly equal to the
node's last one is no new measurement (a real sensor's noise never repeats), and a sensor that
repeats it ``STUCK_SAMPLES`` times in a row is reported stuck until it changes. The scales are
kept within ``SCALE_RANGE``. ``freeze`` stops the updates (the estimate is kept); ``reset``
starts again from the identified model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lap_planner.core.models import thermal as tn
from lap_planner.core.params import NODE_NAMES, ThermalParams

SCALE_RANGE = (0.5, 2.0)
STUCK_SAMPLES = 20
REANCHOR_AFTER = 10              # this many rejections in a row: the filter was wrong, not it
MIN_VARIANCE_DEGC2 = 0.01        # a sensor reporting 0 (unknown) variance: 0.1 degC


@dataclass
class LossEstimator:
    """The filter; ``scale`` (6,) and ``scale_sd`` (6,) are the estimate and its standard
    deviation, ``theta_degC`` (6,) the filtered temperatures."""

    th: ThermalParams
    scale_noise_per_s: float = 2e-5          # random walk of alpha: variance per second
    theta_noise_degC2_per_s: float = 0.01    # model error of the network itself
    initial_scale_sd: float = 0.2
    gate_sigma: float = 5.0
    frozen: bool = False
    x: np.ndarray = field(init=False)
    P: np.ndarray = field(init=False)
    t_s: float = field(init=False, default=-math.inf)
    rejected: int = field(init=False, default=0)
    _last: dict = field(init=False, default_factory=dict)      # node -> (value, repeats)
    _stuck: set = field(init=False, default_factory=set)
    _rejections: dict = field(init=False, default_factory=dict)  # node -> in a row
    _step: tuple | None = field(init=False, default=None)        # (dt, A, M) of the last dt

    def __post_init__(self) -> None:
        self._net = tn.network(self.th)
        self.reset()

    # -- the estimate ---------------------------------------------------------------------------
    @property
    def theta_degC(self) -> np.ndarray:
        return self.x[:6].copy()

    @property
    def scale(self) -> np.ndarray:
        return self.x[6:].copy()

    @property
    def scale_sd(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P)[6:])

    def summary(self) -> dict[str, float]:
        """The estimate for status and logs: ``loss_scale_<node>`` and ``..._sd``."""
        return {**{f"loss_scale_{n}": float(a) for n, a in zip(NODE_NAMES, self.scale)},
                **{f"loss_scale_sd_{n}": float(s) for n, s in zip(NODE_NAMES, self.scale_sd)}}

    @staticmethod
    def from_status(values: dict) -> tuple[np.ndarray, np.ndarray] | None:
        """The scales and sds a status carries (what ``summary`` wrote), None without."""
        try:
            return tuple(np.array([float(values[f"loss_scale{x}_{n}"]) for n in NODE_NAMES])
                         for x in ("", "_sd"))
        except (KeyError, ValueError):
            return None

    def margins_degC(self, margin_degC: np.ndarray, floor_degC: float) -> np.ndarray:
        """The thermal margins to plan with (6,): the configured ones (the identification's
        residuals) shrink with what the filter has learnt, sd / initial sd, never below the
        floor."""
        learnt = np.minimum(1.0, self.scale_sd / self.initial_scale_sd)
        return np.maximum(floor_degC, np.asarray(margin_degC) * learnt)

    def reset(self, theta_degC=None) -> None:
        """Back to the identified model (alpha = 1) with the initial uncertainty."""
        theta = (np.full(6, self.th.coolant_temperature_degC) if theta_degC is None
                 else np.asarray(theta_degC, dtype=float))
        self.x = np.concatenate([theta, np.ones(6)])
        self.P = np.diag(np.concatenate([np.full(6, 100.0),
                                         np.full(6, self.initial_scale_sd ** 2)]))
        self.t_s = -math.inf
        self._last.clear()
        self._stuck.clear()
        self._rejections.clear()

    # -- the filter -----------------------------------------------------------------------------
    def _losses(self, omega_radps: float, p_m_W: float, theta: np.ndarray):
        """Model losses P (6,) [W] per motor and their derivative in each node's own
        temperature (6,)."""
        coef = tn.loss_polynomial(self.th, np.array([omega_radps]), np.array([p_m_W]))
        return tn.polynomial_losses(coef[:, :, 0], theta)

    def predict(self, t_s: float, omega_radps: float, p_m_W: float) -> None:
        """Propagate to ``t_s`` [s] with the inputs held since the last time."""
        if not math.isfinite(self.t_s):
            self.t_s = t_s
            return
        dt = t_s - self.t_s
        if dt <= 0:
            return
        self.t_s = t_s
        if self._step is None or abs(self._step[0] - dt) > 1e-12:   # sensors keep their rate
            self._step = (dt, *tn.step_matrices(self.th, dt))
        _, a, m = self._step
        theta, alpha = self.x[:6], self.x[6:]
        loss, dloss = self._losses(omega_radps, p_m_W, theta)
        self.x[:6] = a @ theta + m @ (alpha * loss + self._net.coolant_W)
        f = np.eye(12)
        f[:6, :6] = a + m @ np.diag(alpha * dloss)
        f[:6, 6:] = m @ np.diag(loss)
        q = np.diag(np.concatenate([np.full(6, self.theta_noise_degC2_per_s * dt),
                                    np.full(6, self.scale_noise_per_s * dt)]))
        self.P = f @ self.P @ f.T + q

    def _reanchor(self, i: int, degC: float) -> None:
        """Take node i's temperature as measured and forget what the filter believed of it
        (its correlations with every other state)."""
        self.x[i] = degC
        self.P[i, :] = self.P[:, i] = 0.0
        self.P[i, i] = 1.0
        self._rejections[NODE_NAMES[i]] = 0

    def observe(self, node: str, degC: float, variance_degC2: float = 0.0) -> str | None:
        """One node's measured temperature at the current time; returns why it was not used
        (None when it was), in words that do not change with the value (a status key)."""
        if node not in NODE_NAMES:
            return f"unknown node {node!r}"
        if not math.isfinite(degC):
            return f"{node}: not finite"
        i = NODE_NAMES.index(node)
        value, repeats = self._last.get(node, (None, 0))
        repeats = repeats + 1 if degC == value else 0
        self._last[node] = (degC, repeats)
        if repeats >= STUCK_SAMPLES:
            self._stuck.add(node)
            return f"{node}: sensor stuck"
        self._stuck.discard(node)
        if repeats:                   # exactly the last value again: no new measurement
            return None
        r = max(variance_degC2, MIN_VARIANCE_DEGC2)
        s = self.P[i, i] + r
        innovation = degC - self.x[i]
        if innovation ** 2 > (self.gate_sigma ** 2) * s:
            self.rejected += 1
            self._rejections[node] = self._rejections.get(node, 0) + 1
            if self._rejections[node] < REANCHOR_AFTER:
                return f"{node}: spike rejected (over {self.gate_sigma:g} sd off)"
            self._reanchor(i, degC)               # it persists: the filter is what was wrong
            return f"{node}: re-anchored at the measurement"
        self._rejections[node] = 0
        k = self.P[:, i] / s
        if self.frozen:                       # the temperatures follow, the scales stay
            k[6:] = 0.0
            self.P[:6, 6:] = self.P[6:, :6] = 0.0
        self.x += k * innovation
        self.P -= np.outer(k, self.P[i, :])
        self.P = 0.5 * (self.P + self.P.T)
        self.x[6:] = np.clip(self.x[6:], *SCALE_RANGE)
        return None


@dataclass
class ConsumptionEstimator:
    """How much more energy the car draws than its plans predict (a race on one budget,
    ``models.battery.RaceEnergy``: there a bias between the plans and the car adds up over
    the laps into an empty battery before the flag). Over each stretch a plan was in use,
    the battery's measured drop against the plan's own drop between the same positions;
    ``scale`` = their ratio over the latest stretches (each older one weighs ``forget`` as
    much), starting from 1 with the weight of ``prior_J`` of energy (which fades as a
    stretch does), held within ``bounds``. A plan taken into use with the car short of its
    first node (a replan starts at the first node ahead of the car) is followed only from
    there (``Plan.covers``, as the setpoints read it): up to it the car follows the plan
    before (``OnlinePlanner.prior``), whose drop counts for that part (the new plan's own is
    nil behind its start: counted so, each stretch missed up to a cell's draw, and the plans
    seemed to draw 14 % less than the car).
    Measured here (short track, closed loop, 2 laps on one budget): the plans' drop summed
    over their stretches within 1.6 % of the battery's."""

    forget: float = 0.9
    prior_J: float = 1e6
    bounds: tuple = (0.7, 1.5)
    _measured_J: float = field(default=0.0, init=False)
    _planned_J: float = field(default=0.0, init=False)
    # (plan, s, energy, the plan followed up to its start or None) of the open stretch
    _open: tuple | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.reset()

    @property
    def scale(self) -> float:
        k = self._measured_J / self._planned_J if self._planned_J > 0 else 1.0
        return float(min(max(k, self.bounds[0]), self.bounds[1]))

    def stretch(self, plan, s_m: float, energy_J: float, prior=None) -> None:
        """Close the stretch of the plan in use at lap position ``s_m`` with the battery at
        ``energy_J`` [J], and open one of ``plan`` (None: no plan in use) from there; ``prior``:
        the plan the car follows until ``plan``'s first node, if it is short of it."""
        if self._open is not None and math.isfinite(energy_J):
            last, s0, e0, before = self._open
            planned = self.planned_drop(last, before, s0, s_m)
            measured = e0 - energy_J
            if math.isfinite(planned) and abs(planned) < 1e8 and abs(measured) < 1e8:
                self._measured_J = self.forget * self._measured_J + measured
                self._planned_J = self.forget * self._planned_J + planned
        before = prior if plan is not None and not plan.covers(s_m) else None
        self._open = None if plan is None else (plan, float(s_m), float(energy_J), before)

    @staticmethod
    def planned_drop(plan, before, s0: float, s1: float) -> float:
        """The model's energy drop (not the scaled one) from ``s0`` to ``s1`` [m] on ``plan``,
        on ``before`` up to ``plan``'s first node where the car was short of it at ``s0``."""
        def drop(p, a, b):
            return (float(p.sample(a)["E_b_J"]) - float(p.sample(b)["E_b_J"])) / p.energy_scale
        if before is None:
            return drop(plan, s0, s1)
        if not plan.covers(s1):                    # the next plan came before this one's start
            return drop(before, s0, s1)
        return drop(before, s0, plan.start_m) + drop(plan, plan.start_m, s1)

    def reset(self) -> None:
        self._measured_J = self._planned_J = self.prior_J
        self._open = None

"""Lumped-parameter thermal network of one interior permanent magnet motor (thesis II-D),
eqs. (17)-(19).

Six nodes, in this order everywhere: sf shaft, rt rotor, pm magnets, st stator, wd windings,
ew end-windings. The energy balance of section II-D in time domain is

    C dtheta/dt = P(x) - K theta + b,      b = k_st,inf * theta_inf * e_st,

with C = diag(c_i) [J/K], K the conductance Laplacian of the edges sf-rt, rt-pm, rt-st, st-wd,
wd-ew plus k_st,inf on the stator's diagonal [W/K]. In space domain (17) the left side becomes
C dtheta/ds * v. The node losses P_i are those of (16) (``models.motor``).

The network is integrated with the trapezoidal rule in s (appendix D: forward Euler is unstable
for stiff nodes), written once in ``network_residual`` for every algebra: the SOCPs, Problem
1, the optimality study and ``simulate``, which re-simulates it along a given speed, motor speed
and motor power with the exact (not relaxed) losses; ``periodic_initial_state`` finds the
long-run condition (19) theta(0) = theta(S).

The heat charged to a cell (``cell_heat_J``) is what the motor dissipates over it when its
inputs (and the time per metre) pass linearly from one node to the next, as the planner's
setpoints do: by Simpson's rule, h/6 P + (h + h+)/3 P_mid + h+/6 P+ with P_mid the loss at the
cell's midpoint inputs, exact for the quadratic losses (16) (and for a loss table's cubic
within one interval of its knots). The trapezoid h/2 P + h+/2 P+
charges 1/6 (x+ - x)^T Q (x+ - x) h more (at an even pace; convexity: never less): nothing
where the inputs hold, and far more where the force swings from drive to regeneration within
the cell (three times the heat of a swing from +F to -F; 0.2-0.5 degC at the end-windings per
such 10 m cell on the short track). The re-simulation averages every cell; the SOCPs average the
cells where the propulsion force along vbar swings (``averaged_cells``), since each averaged
cell costs one more cone per node, and keep the trapezoid (the conservative side) elsewhere.

The limits (18) are ``limits_degC``; the optimisers plan to ``planning_limits_degC``, each
limit less its thermal margin (at least ``thermal.margin_floor_degC``), so that model error
has room before a node reaches its limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_banded

from lap_planner.core.models.algebra import NUMPY
from lap_planner.core.models.motor import (LOSS_TEMPERATURE_REF_DEGC, THETA_REF_DEGC, features,
                                           loss_matrices_at, power_losses,
                                           temperature_coefficient)
from lap_planner.core.models.scale import LOSS
from lap_planner.core.params import LOSS_FEATURES, NODE_NAMES, ThermalParams

EDGES = (("sf", "rt"), ("rt", "pm"), ("rt", "st"), ("st", "wd"), ("wd", "ew"))
IDX = {n: i for i, n in enumerate(NODE_NAMES)}
MAX_NEWTON = 20     # the losses are nearly affine in temperature: 3-4 steps converge


def capacities(th: ThermalParams) -> np.ndarray:
    """c_i [J/K], shape (6,)."""
    return np.array(th.capacity_JpK.as_tuple())


def limits_degC(th: ThermalParams) -> np.ndarray:
    """Table I limits [degC], shape (6,)."""
    return np.array(th.limit_degC.as_tuple())


def margins_degC(th: ThermalParams) -> np.ndarray:
    """The thermal margins the optimisers keep [degC], shape (6,): max(margin, floor)."""
    return np.maximum(np.array(th.margin_degC.as_tuple()), th.margin_floor_degC)


def planning_limits_degC(th: ThermalParams) -> np.ndarray:
    """(18) as planned: each limit less its margin [degC], shape (6,)."""
    return limits_degC(th) - margins_degC(th)


def conductance_matrix(th: ThermalParams) -> np.ndarray:
    """K [W/K], shape (6, 6): heat leaving each node is (K theta - b)."""
    k = np.zeros((6, 6))
    for a, b in EDGES:
        g = getattr(th.conductance_WpK, f"{a}_{b}")
        i, j = IDX[a], IDX[b]
        k[i, i] += g
        k[j, j] += g
        k[i, j] -= g
        k[j, i] -= g
    k[IDX["st"], IDX["st"]] += th.conductance_WpK.st_inf
    return k


def coolant_vector(th: ThermalParams) -> np.ndarray:
    """b [W], shape (6,): the stator's heat path to the coolant at theta_inf."""
    b = np.zeros(6)
    b[IDX["st"]] = th.conductance_WpK.st_inf * th.coolant_temperature_degC
    return b


@dataclass(frozen=True)
class Network:
    """The matrices of the network: C [J/K] (6,), K [W/K] (6, 6), b [W] (6,), and the limits
    (18) the optimisers plan to [degC] (6,) (``planning_limits_degC``)."""

    capacity_JpK: np.ndarray
    conductance_WpK: np.ndarray
    coolant_W: np.ndarray
    limit_degC: np.ndarray


def network(th: ThermalParams) -> Network:
    return Network(capacity_JpK=capacities(th), conductance_WpK=conductance_matrix(th),
                   coolant_W=coolant_vector(th), limit_degC=planning_limits_degC(th))


def _grid(theta, *vectors, ops=NUMPY):
    """Grid vectors (N,) as (6, N) rows when ``theta`` is a whole grid, else as they are."""
    if len(theta.shape) > 1 and theta.shape[1] > 1:
        return [ops.rows(v, 6) if not np.isscalar(v) else v for v in vectors]
    return list(vectors)


def cell_heat_J(theta, loss, loss_next, h, h_next, average=0.0, loss_mid=None, ops=NUMPY):
    """The heat per motor charged to each cell [J]: Simpson's rule where ``average`` is 1 (a
    number or one per cell, (N,); then ``loss_mid`` [W] is the loss at the cell's midpoint
    inputs), the trapezoid where it is 0 (see the module docstring). Shapes as in
    ``network_residual`` (``theta`` tells them)."""
    if loss_mid is None:
        h, h_next = _grid(theta, h, h_next, ops=ops)
        return 0.5 * (ops.mul(loss, h) + ops.mul(loss_next, h_next))
    w_now, w_next, w_mid = _grid(theta, ops.mul(h, 0.5 - average / 3.0),
                                 ops.mul(h_next, 0.5 - average / 3.0),
                                 ops.mul(h + h_next, average / 3.0), ops=ops)
    return ops.mul(loss, w_now) + ops.mul(loss_next, w_next) + ops.mul(loss_mid, w_mid)


def network_residual(net: Network, theta, theta_next, heat_J, h, h_next, ops=NUMPY):
    """(17) over one step [J], zero on a solution:

        C (theta+ - theta) - Q_cell - h/2 (b - K theta) - h+/2 (b - K theta+)

    with the cell's heat Q_cell (``cell_heat_J``) and h = ds_i dt/ds[i], h+ = ds_i dt/ds[i+1]
    [s] (``step_times``; ds_i the cell, so that (h + h+)/2 is the time the car takes over it).
    Either one step ((6,) temperatures [degC], scalar h) or every step of a grid at once
    ((6, N), h of shape (N,)), in any algebra of ``models.algebra``."""
    c, k, b = net.capacity_JpK, net.conductance_WpK, net.coolant_W
    if len(theta.shape) > 1 and theta.shape[1] > 1:
        n = theta.shape[1]
        c, b = ops.cols(c, n), ops.cols(b, n)
    h, h_next = _grid(theta, h, h_next, ops=ops)
    now = ops.mul(b - ops.matmul(k, theta), h)
    nxt = ops.mul(b - ops.matmul(k, theta_next), h_next)
    return ops.mul(c, theta_next - theta) - heat_J - 0.5 * (now + nxt)


def averaged_cells(force, fraction: float) -> np.ndarray:
    """Which cells the SOCPs average (1.0) or charge by the trapezoid (0.0), (N,): a cell
    whose force (N,) [any unit] changes by more than ``fraction`` of its largest magnitude
    between its nodes, and its two neighbours (the swing may move by a cell when solved)."""
    f = np.asarray(force, dtype=float)
    swing = np.abs(np.roll(f, -1) - f) > fraction * np.max(np.abs(f))
    return (swing | np.roll(swing, 1) | np.roll(swing, -1)).astype(float)


def step_times(cell_m, dtds_now, dtds_next, ops=NUMPY):
    """(h, h+) of ``network_residual`` [s]: each cell's length times dt/ds at its two ends."""
    return ops.mul(cell_m, dtds_now), ops.mul(cell_m, dtds_next)


def steady_state_degC(th: ThermalParams, losses_W: np.ndarray) -> np.ndarray:
    """Temperatures [degC], shape (6,), with constant node losses: K theta = P + b."""
    return np.linalg.solve(conductance_matrix(th), np.asarray(losses_W) + coolant_vector(th))


def step_matrices(th: ThermalParams, h_s: float, scheme: str = "trapezoidal"):
    """The discrete map theta+ = A theta + B (P + b) of one step of time h [s].

    trapezoidal: (C + h/2 K) theta+ = (C - h/2 K) theta + h/2 (q + q+) with q = P + b;
    forward Euler: C theta+ = (C - h K) theta + h q. Returns (A, M) with M the matrix that
    multiplies the heat input (for the trapezoid: the mean of both ends)."""
    c, k = np.diag(capacities(th)), conductance_matrix(th)
    if scheme == "euler":
        return np.linalg.solve(c, c - h_s * k), np.linalg.solve(c, h_s * np.eye(6))
    lhs = c + 0.5 * h_s * k
    return np.linalg.solve(lhs, c - 0.5 * h_s * k), np.linalg.solve(lhs, h_s * np.eye(6))


def discrete_eigenvalues(th: ThermalParams, h_s: float, scheme: str) -> np.ndarray:
    """Eigenvalues of the homogeneous map of one step (appendix D), sorted by modulus."""
    lam = np.linalg.eigvals(step_matrices(th, h_s, scheme)[0])
    return lam[np.argsort(-np.abs(lam))]


def loss_polynomial(th: ThermalParams, omega_radps, p_m_W) -> np.ndarray:
    """Node losses as cubics in each node's own temperature (degC), P_i = sum_k c[k, i]
    theta_i^k, coefficients c (4, 6, N): eq. (16) with its temperature feature (wd, ew) and
    its temperature factor (``motor.temperature_factor``) written out; a node with neither
    has a constant only."""
    w = np.atleast_1d(np.asarray(omega_radps, dtype=float))
    coef = np.zeros((4, 6, w.size))
    for i, nd in enumerate(NODE_NAMES):
        q = LOSS * loss_matrices_at(th, nd, w)               # (N, k, k) [W]
        x = features(nd, w, p_m_W, 0.0)                     # theta feature = 0
        quad = np.zeros((3, w.size))                        # x^T Q x = q0 + q1 t + q2 t^2
        quad[0] = np.einsum("in,nij,jn->n", x, q, x) + LOSS * power_losses(th, nd, w, p_m_W)
        if LOSS_FEATURES[nd] == 4:
            quad[1] = 2.0 * np.einsum("nj,jn->n", q[:, 3], x) / THETA_REF_DEGC
            quad[2] = q[:, 3, 3] / THETA_REF_DEGC ** 2
        beta = temperature_coefficient(th, nd)              # (1 - 20 beta) + beta t
        coef[:3, i] = (1.0 - beta * LOSS_TEMPERATURE_REF_DEGC) * quad
        coef[1:, i] += beta * quad
    return coef


def polynomial_losses(coef: np.ndarray, theta_degC):
    """The losses of ``loss_polynomial`` coefficients (4, 6, ...) at temperatures theta
    (6, ...) [degC], and their slope in theta: two arrays like theta."""
    t = np.asarray(theta_degC, dtype=float)
    c0, c1, c2, c3 = coef
    return ((c3 * t + c2) * t + c1) * t + c0, (3.0 * c3 * t + 2.0 * c2) * t + c1


def _step_jacobians(net: Network, coef, t0, t1, h0, h1):
    """Every cell's residual of (17) [J] along a trajectory (t0 = theta_i, t1 = theta_i+1,
    (6, N) [degC]; h0, h1 (N,) [s]) and its Jacobians in t1 and t0, each (N, 6, 6); ``coef``
    holds the loss polynomials (``loss_polynomial``) at the nodes i, i+1 and the midpoints.
    The heat is linear in the losses, so its slopes are ``cell_heat_J`` of the losses'
    slopes (the midpoint's halved: it sits at (t0 + t1) / 2)."""
    now, nxt, mids = coef
    loss0, slope0 = polynomial_losses(now, t0)
    loss1, slope1 = polynomial_losses(nxt, t1)
    lossm, slopem = polynomial_losses(mids, 0.5 * (t0 + t1))
    heat = cell_heat_J(t0, loss0, loss1, h0, h1, 1.0, lossm)
    resid = network_residual(net, t0, t1, heat, h0, h1)
    zero = np.zeros_like(t0)
    dheat1 = cell_heat_J(t0, zero, slope1, h0, h1, 1.0, 0.5 * slopem)          # (6, N)
    dheat0 = cell_heat_J(t0, slope0, zero, h0, h1, 1.0, 0.5 * slopem)
    cap, k, eye = np.diag(net.capacity_JpK), net.conductance_WpK, np.eye(6)
    d1 = cap + 0.5 * h1[:, None, None] * k - eye * dheat1.T[:, None, :]
    d0 = -cap + 0.5 * h0[:, None, None] * k - eye * dheat0.T[:, None, :]
    return resid, d1, d0


def _banded(d1, d0):
    """The block lower-bidiagonal Jacobian of the trajectory (unknowns theta_1..theta_N, six
    per node, in node order) in ``scipy.linalg.solve_banded``'s (11, 5) band storage."""
    n = d1.shape[0]
    ab = np.zeros((17, 6 * n))
    r, c = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
    base = 6 * np.arange(n)[:, None, None]
    for block, shift in ((d1, 0), (d0[1:], 6)):
        rows = (base[:block.shape[0]] + shift + r).ravel()
        cols = (base[:block.shape[0]] + c).ravel()
        ab[5 + rows - cols, cols] = block.ravel()
    return ab


def simulate(th: ThermalParams, cell_m, v_mps, omega_radps, p_m_W, theta0_degC,
             tolerance_K: float = 1e-9, jacobian: bool = False):
    """Re-simulation over one lap with the exact losses (16) [degC], (6, N+1).

    Node i -> i+1 (a cell of ``cell_m`` [m]: one number or (N,), N >= 2) uses the speeds at
    both ends and the heat of the cell with its inputs linear between them (``cell_heat_J``,
    averaged: node N is node 0 of the next lap). The windings' losses depend on their own
    temperature (a cubic at most), so the trajectory solves (17) for every cell at once by
    Newton's method (its Jacobian is block lower-bidiagonal: a banded solve), until no
    temperature moves by ``tolerance_K``. With ``jacobian=True`` also returns
    d theta(S) / d theta(0), (6, 6)."""
    v = np.asarray(v_mps, dtype=float)
    n = v.size
    w, p = (np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in (omega_radps, p_m_W))
    ends = loss_polynomial(th, w, p)
    nxt = (np.arange(n) + 1) % n
    coef = (ends, ends[:, :, nxt],
            loss_polynomial(th, 0.5 * (w + w[nxt]), 0.5 * (p + p[nxt])))
    net = network(th)
    h0, h1 = step_times(np.broadcast_to(np.asarray(cell_m, dtype=float), (n,)), 1.0 / v,
                        1.0 / v[nxt])
    start = np.asarray(theta0_degC, dtype=float)
    theta = np.repeat(start[:, None], n + 1, axis=1)
    for _ in range(MAX_NEWTON):
        resid, d1, d0 = _step_jacobians(net, coef, theta[:, :-1], theta[:, 1:], h0, h1)
        step = solve_banded((11, 5), _banded(d1, d0), -resid.T.ravel())
        theta[:, 1:] += step.reshape(n, 6).T
        if np.max(np.abs(step)) < tolerance_K:
            break
    if not jacobian:
        return theta
    _, d1, d0 = _step_jacobians(net, coef, theta[:, :-1], theta[:, 1:], h0, h1)
    first = np.zeros((6 * n, 6))
    first[:6] = -d0[0]
    sens = solve_banded((11, 5), _banded(d1, d0), first)[-6:]
    return theta, sens


def simulate_in_time(th: ThermalParams, t_s, omega_radps, p_m_W, theta0_degC) -> np.ndarray:
    """``simulate`` along samples in time t_s (K,) [s] from theta0 [degC], (6, K): the time
    grid as a space grid of unit cells at speed 1 / dt (the last sample's step is the one
    before it; repeated stamps a microsecond apart)."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return np.asarray(theta0_degC, dtype=float).reshape(6, 1)[:, :t.size]
    dt = np.diff(t, append=2.0 * t[-1] - t[-2])
    return simulate(th, 1.0, 1.0 / np.maximum(dt, 1e-6), omega_radps, p_m_W,
                    theta0_degC)[:, :-1]


def periodic_initial_state(th: ThermalParams, cell_m, v_mps, omega_radps, p_m_W,
                           iterations: int = 6) -> np.ndarray:
    """theta(0) [degC], shape (6,), with theta(S) = theta(0) (long run, eq. (19)).

    Newton on the fixed point of the lap map with its exact Jacobian; the map is nearly
    affine, so two or three laps suffice."""
    t0 = np.full(6, th.coolant_temperature_degC)
    for _ in range(iterations):
        theta, sens = simulate(th, cell_m, v_mps, omega_radps, p_m_W, t0, jacobian=True)
        step = np.linalg.solve(sens - np.eye(6), t0 - theta[:, -1])
        t0 = t0 + step
        if np.max(np.abs(step)) < 1e-7:
            break
    return t0

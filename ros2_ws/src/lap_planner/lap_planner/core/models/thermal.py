"""Lumped-parameter thermal network of one interior permanent magnet motor (thesis II-D).

Six nodes, in this order everywhere: sf shaft, rt rotor, pm magnets, st stator, wd windings,
ew end-windings. The energy balance of section II-D in time domain is

    C dtheta/dt = P(x) - K theta + b,      b = k_st,inf * theta_inf * e_st,

with C = diag(c_i) [J/K], K the conductance Laplacian of the edges sf-rt, rt-pm, rt-st, st-wd,
wd-ew plus k_st,inf on the stator's diagonal [W/K]. In space domain (17) the left side becomes
C dtheta/ds * v. Node losses (16) are P_i = x_i^T Q_i x_i with the normalised features of
``params.LOSS_FEATURES`` (omega_m / 1000 rad/s, P_m / 100 kW per motor, theta / 100 degC).

The network is integrated with the trapezoidal rule in s (appendix D: forward Euler is unstable
for stiff nodes). ``simulate`` re-simulates it along a given speed, motor speed and motor
power, with the exact (not relaxed) losses; ``periodic_initial_state`` finds the long-run
condition (19) theta(0) = theta(S).
"""

from __future__ import annotations

import numpy as np

from lap_planner.core.params import LOSS_FEATURES, NODE_NAMES, ThermalParams

OMEGA_REF_RADPS = 1000.0
POWER_REF_W = 1e5
THETA_REF_DEGC = 100.0
EDGES = (("sf", "rt"), ("rt", "pm"), ("rt", "st"), ("st", "wd"), ("wd", "ew"))
IDX = {n: i for i, n in enumerate(NODE_NAMES)}


def capacities(th: ThermalParams) -> np.ndarray:
    """c_i [J/K], shape (6,)."""
    return np.array(th.capacity_JpK.as_tuple())


def limits_degC(th: ThermalParams) -> np.ndarray:
    """Table I limits [degC], shape (6,)."""
    return np.array(th.limit_degC.as_tuple())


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


def features(node: str, omega_radps, p_m_W, theta_degC) -> np.ndarray:
    """x_i of eq. (16), normalised, shape (k, N)."""
    w = np.atleast_1d(np.asarray(omega_radps, dtype=float)) / OMEGA_REF_RADPS
    ones = np.ones_like(w)
    cols = [ones, w]
    if LOSS_FEATURES[node] >= 3:
        cols.append(np.broadcast_to(np.asarray(p_m_W, dtype=float) / POWER_REF_W, w.shape))
    if LOSS_FEATURES[node] == 4:
        cols.append(np.broadcast_to(np.asarray(theta_degC, dtype=float) / THETA_REF_DEGC,
                                    w.shape))
    return np.vstack(cols)


def node_losses_W(th: ThermalParams, omega_radps, p_m_W, theta_degC) -> np.ndarray:
    """P_i = x_i^T Q_i x_i [W] for every node, shape (6, N); ``theta_degC`` shape (6, N)."""
    theta = np.asarray(theta_degC, dtype=float).reshape(6, -1)
    out = []
    for n in NODE_NAMES:
        x = features(n, omega_radps, p_m_W, theta[IDX[n]])
        out.append(np.einsum("in,ij,jn->n", x, th.losses.matrix(n), x))
    return np.array(out)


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


def loss_polynomial(th: ThermalParams, omega_radps, p_m_W):
    """Node losses as P_i = a_i + b_i theta_i + c_i theta_i^2 (theta in degC), each (6, N):
    eq. (16) with the temperature feature written out (b = c = 0 for sf, rt, pm, st)."""
    w = np.atleast_1d(np.asarray(omega_radps, dtype=float))
    a, b, c = (np.zeros((6, w.size)) for _ in range(3))
    for i, nd in enumerate(NODE_NAMES):
        q = th.losses.matrix(nd)
        x = features(nd, w, p_m_W, 0.0)                     # theta feature = 0
        a[i] = np.einsum("in,ij,jn->n", x, q, x)
        if LOSS_FEATURES[nd] == 4:
            b[i] = 2.0 * (q[3] @ x) / THETA_REF_DEGC
            c[i] = q[3, 3] / THETA_REF_DEGC ** 2
    return a, b, c


def simulate(th: ThermalParams, ds_m: float, v_mps, omega_radps, p_m_W, theta0_degC,
             newton_iterations: int = 3, jacobian: bool = False):
    """Trapezoidal re-simulation over one lap with the exact losses (16) [degC], (6, N+1).

    Node i -> i+1 uses the losses and speeds at both ends (node N is node 0 of the next lap).
    The windings' losses depend on their own temperature (quadratically), so each step solves
    its implicit equation by Newton's method. With ``jacobian=True`` also returns
    d theta(S) / d theta(0), (6, 6), propagated step by step."""
    v = np.asarray(v_mps, dtype=float)
    n = v.size
    a, b, c = loss_polynomial(th, omega_radps, p_m_W)
    cap, k, heat = capacities(th), conductance_matrix(th), coolant_vector(th)
    h = ds_m / v
    theta = np.empty((6, n + 1))
    theta[:, 0] = theta0_degC
    sens = np.eye(6)
    for i in range(n):
        j = (i + 1) % n
        t0 = theta[:, i]
        q0 = a[:, i] + (b[:, i] + c[:, i] * t0) * t0 - k @ t0 + heat
        rhs = cap * t0 + 0.5 * h[i] * q0 + 0.5 * h[j] * heat
        t1 = t0.copy()
        for _ in range(newton_iterations):
            loss1 = a[:, j] + (b[:, j] + c[:, j] * t1) * t1
            resid = cap * t1 + 0.5 * h[j] * (k @ t1 - loss1) - rhs
            jac = np.diag(cap) + 0.5 * h[j] * (k - np.diag(b[:, j] + 2 * c[:, j] * t1))
            t1 = t1 - np.linalg.solve(jac, resid)
        theta[:, i + 1] = t1
        if jacobian:
            jac = np.diag(cap) + 0.5 * h[j] * (k - np.diag(b[:, j] + 2 * c[:, j] * t1))
            prev = np.diag(cap) - 0.5 * h[i] * (k - np.diag(b[:, i] + 2 * c[:, i] * t0))
            sens = np.linalg.solve(jac, prev @ sens)
    return (theta, sens) if jacobian else theta


def periodic_initial_state(th: ThermalParams, ds_m: float, v_mps, omega_radps, p_m_W,
                           iterations: int = 6) -> np.ndarray:
    """theta(0) [degC], shape (6,), with theta(S) = theta(0) (long run, eq. (19)).

    Newton on the fixed point of the lap map with its exact Jacobian; the map is nearly
    affine, so two or three laps suffice."""
    t0 = np.full(6, th.coolant_temperature_degC)
    for _ in range(iterations):
        theta, sens = simulate(th, ds_m, v_mps, omega_radps, p_m_W, t0, jacobian=True)
        step = np.linalg.solve(sens - np.eye(6), t0 - theta[:, -1])
        t0 = t0 + step
        if np.max(np.abs(step)) < 1e-7:
            break
    return t0

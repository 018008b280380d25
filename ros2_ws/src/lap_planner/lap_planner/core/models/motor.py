"""The motors (thesis II-B, II-C), eqs. (9), (12)-(16), for ``motor.count`` identical motors
lumped into one, each equation written once.

- (9)  motor speed   omega_m = gamma * gamma_fd / r_w * v
- (12) torque limit  |F_m| <= n * gamma * gamma_fd * T_max / r_w
- (13) power limit   |F_m| <= n * (c_m1 * gamma * gamma_fd / r_w + c_m2 / v), for the line
  of the thesis and for any further pieces (``motor.power_pieces_*``: chords of a concave
  power envelope past its knee, each one more linear row)
- (14) speed limit   v <= omega_max * r_w / (gamma * gamma_fd)
- (15) losses        P_dc = P_m + (alpha_m / n) * P_m^2   (n motors sharing P_m equally)
- (16) node losses   P_i = x_i^T Q_i(omega_m) x_i per motor, x_i = [1, omega_m, P_m, theta_i]
  normalised (``LOSS_FEATURES``: the first 2, 3 or 4 of them), Q_i(omega_m) a table over the
  motor speed (``speed_weights``: PSD at every speed; one knot is the thesis' constant Q_i),
  plus, at each knot, c_ij . (h(p), p^4) with p = P_m / 100 kW, h(p) = sqrt(p^2 + delta^2) -
  delta a smoothed |p| (``power_terms``: both convex in P_m, coefficients >= 0, so the loss
  stays convex at every speed; zero is the thesis' form), all
  times 1 + beta_i (theta_i - 20 degC) where a node has a temperature coefficient beta_i
  (copper's resistance; ``temperature_factor``: Problem 3 reads it at given temperatures
  thetabar, as it reads the table at vbar; the NLP and the re-simulation at their own),
  and with them the DC force F_dc = F_m + n sum_i P_i / v that replaces (15) in Problem 3.

The thesis writes (12) and (13) without gamma_fd; with gamma_fd = 1 (our default) they agree,
and with another final drive the force at the wheel stays consistent with (9). F_m is the motor
force referred to the wheels, before drivetrain losses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lap_planner.core.models.algebra import NUMPY
from lap_planner.core.models.scale import FORCE, LETHARGY, LOSS
from lap_planner.core.params import LOSS_FEATURES, NODE_NAMES, Config, ThermalParams

OMEGA_REF_RADPS = 1000.0      # normalisation of the loss features x_i of (16)
POWER_REF_W = 1e5
THETA_REF_DEGC = 100.0
LOSS_TEMPERATURE_REF_DEGC = 20.0   # where a temperature factor of (16) is 1 (copper's R_20)
HYPERBOLA_DELTA = 0.05        # h(p) = sqrt(p^2 + delta^2) - delta, p in POWER_REF_W: |p|
                              # rounded over +-5 kW (smooth for IPOPT, one cone in the SOCP)


def wheel_ratio(cfg: Config, gamma=1.0):
    """(9): omega_m / v = gamma * gamma_fd / r_w [rad/m]."""
    return np.asarray(gamma) * (cfg.vehicle.final_drive_ratio / cfg.vehicle.wheel_radius_m)


@dataclass(frozen=True)
class Limits:
    """(12)-(14) of all motors as |F_m| <= torque_N * gamma, |F_m| <= ratio_N * gamma + power_W
    * dt/ds for each (ratio_N, power_W) of power_pieces, and gamma * speed_ratio_1pm <=
    max_speed_radps * dt/ds."""

    torque_N: float          # n T_max gamma_fd / r_w [N per unit ratio]
    power_pieces: tuple      # every piece of (13), the thesis' line first: (n c_m1 gamma_fd /
                             # r_w [N per unit ratio], n c_m2 [W]) each
    speed_ratio_1pm: float   # gamma_fd / r_w [rad/m per unit ratio]
    max_speed_radps: float


def limits(cfg: Config) -> Limits:
    m, r = cfg.motor, float(wheel_ratio(cfg))
    c1 = (m.power_limit_c1_Nm,) + m.power_pieces_c1_Nm
    c2 = (m.power_limit_c2_W,) + m.power_pieces_c2_W
    return Limits(torque_N=m.count * m.max_torque_Nm * r,
                  power_pieces=tuple((m.count * a * r, m.count * b) for a, b in zip(c1, c2)),
                  speed_ratio_1pm=r, max_speed_radps=m.max_speed_radps)


def limit_rows(lim: Limits, f_m, gamma, dtds) -> list:
    """(12)-(14) scaled (F_m in FORCE, dt/ds in LETHARGY units), rows >= 0; (13) once per
    piece."""
    torque = lim.torque_N / FORCE * gamma
    rows = [torque - f_m, torque + f_m]
    for ratio_N, power_W in lim.power_pieces:
        power = ratio_N / FORCE * gamma + power_W * LETHARGY / FORCE * dtds
        rows += [power - f_m, power + f_m]
    return rows + [lim.max_speed_radps * LETHARGY * dtds - lim.speed_ratio_1pm * gamma]


def power_rows(lim: Limits) -> slice:
    """The rows of ``limit_rows`` that are (13), two per piece."""
    return slice(2, 2 + 2 * len(lim.power_pieces))


def power_row_gain(dtds):
    """d (a row of (13)) / d (the motors' power limit, every piece's c_m2 at once) [FORCE
    per W] at dt/ds [LETHARGY units]: what one more watt of the limit adds to the force."""
    return LETHARGY / FORCE * dtds


def max_motor_force_N(cfg: Config, gamma, v_mps):
    """Largest |F_m| [N] at speed v from (12) and every piece of (13); (14) is checked
    separately."""
    lim = limits(cfg)
    v = np.maximum(np.asarray(v_mps, dtype=float), 1e-9)
    g = np.asarray(gamma)
    out = lim.torque_N * g
    for ratio_N, power_W in lim.power_pieces:
        out = np.minimum(out, ratio_N * g + power_W / v)
    return out


def max_motor_speed_mps(cfg: Config, gamma):
    """(14): vehicle speed at the motor's maximum speed [m/s]."""
    return cfg.motor.max_speed_radps / wheel_ratio(cfg, gamma)


def dc_loss_alpha_perW(cfg: Config) -> float:
    """(15): alpha of the lumped car, P_dc = P_m + alpha P_m^2 with P_m of all motors."""
    return cfg.motor.loss_alpha_perW / cfg.motor.count


# -- (16) node losses ----------------------------------------------------------------------------

def loss_features(node: str, ones, omega_radps, p_m_W, theta_degC) -> list:
    """x_i of (16), normalised, as a list of rows in any algebra: [1, omega_m, P_m per motor,
    theta_i][:k] with k = LOSS_FEATURES[node]."""
    rows = [ones, omega_radps / OMEGA_REF_RADPS, p_m_W / POWER_REF_W,
            theta_degC / THETA_REF_DEGC]
    return rows[:LOSS_FEATURES[node]]


def power_terms(p_m_W, ops=NUMPY) -> list:
    """The convex terms of the power per motor in (16) beside x^T Q x, in any algebra, one
    grid row each: h(p) = sqrt(p^2 + delta^2) - delta and p^4, p = P_m / POWER_REF_W (the
    plant's copper follows |torque|^1.6 below its base speed, a reluctance torque's, and
    rises faster than torque^2 in field weakening: a quadratic misses either by 3-9 %)."""
    p = p_m_W * (1.0 / POWER_REF_W)
    p2 = ops.mul(p, p)
    return [ops.sqrt(p2 + HYPERBOLA_DELTA ** 2) - HYPERBOLA_DELTA, ops.mul(p2, p2)]


def power_part(th: ThermalParams, node: str, terms: list, weights: list, ops=NUMPY):
    """sum_j w_j c_ij . terms of a node [LOSS units] (``power_terms`` rows, the table's
    ``speed_weights`` rows); 0 where the node has none."""
    total = 0
    for w, c in zip(weights, th.losses.power_coefficients(node) / LOSS):
        for cj, term in zip(c, terms):
            if cj != 0.0:
                total = total + ops.mul(w, cj * term)
    return total


def loss_matrices(th: ThermalParams, node: str) -> np.ndarray:
    """Q_i of (16) at the knots of the loss table [LOSS units], (K, k, k)."""
    return th.losses.matrices(node) / LOSS


def smoothstep(t, ops=NUMPY):
    """3 t^2 - 2 t^3 of t clipped to [0, 1] (any algebra): 0 to 1 with zero slope at both
    ends, so a weight built of it has a continuous slope everywhere."""
    t = ops.maximum(ops.minimum(t, 1.0), 0.0)
    return ops.mul(ops.mul(t, t), 3.0 - 2.0 * t)


def speed_weights(knots, omega_radps, ops=NUMPY) -> list:
    """The weight of each knot of a loss table at the motor speeds omega (any algebra), one
    grid row per knot: >= 0 and summing to one, 1 at its own knot, passing from one knot to
    the next along ``smoothstep`` of the position between them and held beyond the outer
    ones; a one-knot table weighs 1. So Q_i(omega) is a convex combination of PSD matrices
    (PSD at every speed), equals the table at its knots, and is continuous with a continuous
    slope: a linear reading's kink at a knot made the SOCP's best ratio jump across it from
    one Algorithm 1 iteration to the next, and stopped IPOPT."""
    k = np.asarray(knots, dtype=float)
    if k.size == 1:
        return [1.0]
    out = []
    for j in range(k.size):
        rise = smoothstep((omega_radps - k[j - 1]) * (1.0 / (k[j] - k[j - 1])), ops) \
            if j > 0 else None
        fall = smoothstep((k[j + 1] - omega_radps) * (1.0 / (k[j + 1] - k[j])), ops) \
            if j < k.size - 1 else None
        out.append(rise if fall is None else fall if rise is None else ops.minimum(rise, fall))
    return out


def speed_weight_matrix(knots, omega_radps) -> np.ndarray:
    """``speed_weights`` in numpy as one array, (K, N)."""
    w = np.atleast_1d(np.asarray(omega_radps, dtype=float))
    rows = speed_weights(knots, w)
    return np.broadcast_to(np.array(rows).reshape(len(rows), -1), (len(rows), w.size))


def loss_matrices_at(th: ThermalParams, node: str, omega_radps) -> np.ndarray:
    """Q_i(omega) of (16) at each motor speed [LOSS units], (N, k, k): PSD at every speed."""
    weights = speed_weight_matrix(th.losses.speed_grid_radps, omega_radps)
    return np.einsum("jn,jab->nab", weights, loss_matrices(th, node))


def quadratic_form(q: np.ndarray, x: list, ops=NUMPY):
    """x^T q x over the grid, with x a list of k rows (any algebra; zero entries skipped)."""
    total = 0
    for a in range(q.shape[0]):
        for b in range(q.shape[0]):
            if q[a, b] != 0.0:
                total = total + q[a, b] * ops.mul(x[a], x[b])
    return total


def temperature_coefficient(th: ThermalParams, node: str) -> float:
    """beta_i [1/K] of (16)'s temperature factor (0: none, the thesis' form)."""
    return float(getattr(th.losses.temperature_coeff_perK, node))


def temperature_factor(th: ThermalParams, node: str, theta_degC, ops=NUMPY):
    """1 + beta_i (theta_i - LOSS_TEMPERATURE_REF_DEGC) in any algebra (a resistance's
    temperature law): what a node's quadratic form x^T Q_i x is multiplied by."""
    beta = temperature_coefficient(th, node)
    return 1.0 + beta * (theta_degC - LOSS_TEMPERATURE_REF_DEGC)


def node_loss(th: ThermalParams, node: str, x: list, omega_radps, p_m_W, ops=NUMPY,
              theta_degC=None):
    """(16) for one node in any algebra [LOSS units]: x^T Q_i(omega) x = sum_j w_j(omega)
    x^T Q_ij x over the knots of the loss table (``speed_weights``), with x the features of
    ``loss_features`` at the same points (P_m per motor ``p_m_W``), plus its power terms
    (``power_part``), times the node's temperature factor at
    ``theta_degC`` where it has one (``temperature_factor``)."""
    q = loss_matrices(th, node)
    weights = speed_weights(th.losses.speed_grid_radps, omega_radps, ops)
    if not th.losses.speed_dependent:
        total = quadratic_form(q[0], x, ops)
    else:
        total = 0
        for w, qj in zip(weights, q):
            total = total + ops.mul(w, quadratic_form(qj, x, ops))
    if th.losses.power_shaped:
        total = total + power_part(th, node, power_terms(p_m_W, ops), weights, ops)
    if temperature_coefficient(th, node) > 0:
        total = ops.mul(temperature_factor(th, node, theta_degC, ops), total)
    return total


def node_losses_W(th: ThermalParams, omega_radps, p_m_W, theta_degC) -> np.ndarray:
    """(16) [W] for every node, shape (6, N); ``theta_degC`` shape (6, N), P_m per motor."""
    theta = np.asarray(theta_degC, dtype=float).reshape(6, -1)
    out = []
    for i, n in enumerate(NODE_NAMES):
        x = features(n, omega_radps, p_m_W, theta[i])
        out.append((np.einsum("in,nij,jn->n", x, loss_matrices_at(th, n, omega_radps), x)
                    + power_losses(th, n, omega_radps, p_m_W))
                   * temperature_factor(th, n, theta[i]))
    return np.array(out) * LOSS


def power_coefficients_at(th: ThermalParams, node: str, omega_radps) -> np.ndarray:
    """The power terms' coefficients of a node at each motor speed, the table's weights
    applied [LOSS units], (N, terms): what multiplies ``power_terms`` there."""
    weights = speed_weight_matrix(th.losses.speed_grid_radps, omega_radps)
    return weights.T @ (th.losses.power_coefficients(node) / LOSS)


def power_losses(th: ThermalParams, node: str, omega_radps, p_m_W) -> np.ndarray:
    """A node's power terms (``power_part``) in numpy over the grid [LOSS units], (N,)."""
    w = np.atleast_1d(np.asarray(omega_radps, dtype=float))
    p = np.broadcast_to(np.asarray(p_m_W, dtype=float), w.shape)
    return np.einsum("nt,tn->n", power_coefficients_at(th, node, w), np.array(power_terms(p)))


def features(node: str, omega_radps, p_m_W, theta_degC) -> np.ndarray:
    """x_i of (16) in numpy, shape (k, N) (identification, reports)."""
    w = np.atleast_1d(np.asarray(omega_radps, dtype=float))
    rows = loss_features(node, np.ones_like(w), w, np.asarray(p_m_W, dtype=float),
                         np.asarray(theta_degC, dtype=float))
    return np.vstack([np.broadcast_to(r, w.shape) for r in rows])


def dc_force(count: int, f_m, total_loss, dtds_spm, ops=NUMPY):
    """(16) in the force balance: F_dc = F_m + n sum_i P_i dt/ds, scaled (forces in FORCE,
    ``total_loss`` = sum_i P_i in LOSS units per motor, dt/ds in SI)."""
    return f_m + ops.mul(total_loss, count * LOSS / FORCE * dtds_spm)

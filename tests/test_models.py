"""The model stated once (``core.models``): each equation gives the same numbers in every
algebra it is evaluated in, and the variants are types."""

from __future__ import annotations

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from conftest import copper_factor, override, power_shaped, speed_table
from lap_planner.core.models import battery as bt
from lap_planner.core.models import motor as mt
from lap_planner.core.models import thermal as tn
from lap_planner.core.models import vehicle as vh
from lap_planner.core.models.algebra import CASADI, CVXPY, NUMPY
from lap_planner.core.models.scenario import SCENARIOS, scenario
from lap_planner.core.models.transmission import CVT, FGT, transmission
from lap_planner.core.ocp import problem3_blocks

N = 7


def _values(rng):
    return dict(omega=rng.uniform(200, 1000, N),
                theta=rng.uniform(40, 150, (6, N + 1)), loss=rng.uniform(0, 3000, (6, N)),
                loss_mid=rng.uniform(0, 3000, (6, N)),
                dtds=rng.uniform(1 / 90, 1 / 20, N), f_m=rng.uniform(-8, 8, N),
                gamma=rng.uniform(2, 4, N), e_b=rng.uniform(10, 50, N + 1),
                p_oc=rng.uniform(5, 8, N), f_i=rng.uniform(0, 9, N))


def _equations(cfg, v, ops, omega, temps):
    """Every shared equation of the models on the same operands, as flat rows; ``omega`` reads
    the loss table and ``temps`` a temperature factor (data in the SOCPs, variables in
    Problem 1)."""
    n = N
    cell = np.linspace(5.0, 40.0, n)                 # a non-uniform grid
    h, h_next = tn.step_times(cell, v["dtds"], ops.shift(v["dtds"]), ops)
    net = tn.network(cfg.thermal)
    average = np.arange(n) % 2.0                      # every other cell averaged
    theta = v["theta"][:, :n]
    rows = [tn.network_residual(net, theta, v["theta"][:, 1:], tn.cell_heat_J(
        theta, v["loss"], ops.shift(v["loss"]), h, h_next, average, v["loss_mid"], ops),
        h, h_next, ops)]
    rows += mt.limit_rows(mt.limits(cfg), v["f_m"], v["gamma"], v["dtds"] / 1e-2)
    res = vh.resistance(cfg, cfg.mass_kg, np.linspace(-0.05, 0.05, n))
    rows.append(vh.propulsion_force(res, cell, v["e_b"][:n], ops.shift(v["e_b"][:n]), ops))
    rows += bt.open_circuit_rows(cfg.battery, v["e_b"][:n], v["p_oc"])
    rows.append(bt.energy_step(cell, v["e_b"][:n], v["e_b"][1:], v["f_i"], ops))
    rows.append(vh.lap_time(cell, v["dtds"], ops))
    for node in ("sf", "wd"):
        p_m = 1e4 * v["f_m"]
        x = mt.loss_features(node, ops.ones(n), ops.mul(v["gamma"], 300.0 * np.ones(n)),
                             p_m, 100.0 * ops.row(v["theta"], 4, n))
        rows.append(mt.node_loss(cfg.thermal, node, x, omega, p_m, ops,
                                 100.0 * ops.row(temps, 4, n)))
    return rows


VARIANTS = {"one Q": lambda c: c, "speed table": speed_table,
            "copper factor": lambda c: copper_factor(speed_table(c)),
            "power terms": lambda c: power_shaped(copper_factor(speed_table(c)))}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_each_equation_agrees_in_numpy_cvxpy_and_casadi(cfg, variant):
    cfg = VARIANTS[variant](cfg)
    rng = np.random.default_rng(3)
    v = _values(rng)
    ref = [np.ravel(np.asarray(r, dtype=float), order="F")
           for r in _equations(cfg, v, NUMPY, v["omega"], v["theta"])]
    # CVXPY: the operands as Variables with their value set
    cv = {k: cp.Variable(a.shape, value=a) for k, a in v.items()}
    got = [np.ravel(np.asarray(r.value, dtype=float), order="F")
           for r in _equations(cfg, cv, CVXPY, v["omega"], v["theta"])]
    for a, b in zip(ref, got):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-9)
    # CasADi: symbols (vectors as columns) evaluated at the same values
    sym = {k: ca.SX.sym(k, *(a.shape if a.ndim == 2 else (a.size, 1))) for k, a in v.items()}
    exprs = _equations(cfg, sym, CASADI, sym["omega"], sym["theta"])
    f = ca.Function("f", list(sym.values()), [ca.vec(e) for e in exprs])
    out = f(*[ca.DM(a if a.ndim == 2 else a[:, None]) for a in v.values()])
    for a, b in zip(ref, out):
        np.testing.assert_allclose(np.asarray(b).ravel(), a, rtol=1e-12, atol=1e-9)


def test_resimulation_satisfies_the_network_it_shares_with_the_socp(cfg):
    """``simulate`` solves the same (17) the SOCPs and Problem 1 constrain: along its result
    the shared residual vanishes with the exact losses at each node and at each cell's
    midpoint inputs (every cell averaged)."""
    rng = np.random.default_rng(5)
    n = 60
    v = rng.uniform(30, 80, n)
    w, p = v * 7.25, rng.uniform(-5e4, 1e5, n)
    theta = tn.simulate(cfg.thermal, 10.0, v, w, p, np.full(6, 65.0))
    loss = mt.node_losses_W(cfg.thermal, w, p, theta[:, :-1])
    loss_next = mt.node_losses_W(cfg.thermal, np.roll(w, -1), np.roll(p, -1), theta[:, 1:])
    mid = mt.node_losses_W(cfg.thermal, 0.5 * (w + np.roll(w, -1)), 0.5 * (p + np.roll(p, -1)),
                           0.5 * (theta[:, :-1] + theta[:, 1:]))
    h, h_next = tn.step_times(10.0, 1 / v, 1 / np.roll(v, -1))
    heat = tn.cell_heat_J(theta[:, :-1], loss, loss_next, h, h_next, 1.0, mid)
    r = tn.network_residual(tn.network(cfg.thermal), theta[:, :-1], theta[:, 1:], heat, h,
                            h_next)
    assert np.max(np.abs(r)) < 1e-6 * np.max(np.abs(loss * h))


def test_the_cell_average_is_the_integral_of_the_loss_with_linear_inputs(cfg):
    """Simpson's cell heat equals a fine quadrature of the loss (16) with the motor speed,
    power and time per metre linear across the cell, and at an even pace never exceeds the
    trapezoid's; for a swing from drive to regeneration the trapezoid charges far more."""
    th = cfg.thermal
    theta = np.full(6, 120.0)
    for p0, p1 in ((80e3, -80e3), (60e3, 65e3), (0.0, 100e3)):
        w0, w1, d0, d1, cell = 900.0, 950.0, 1 / 50, 1 / 52, 10.0
        tau = (np.arange(20000) + 0.5) / 20000               # midpoint rule, fine
        w, p, d = (a + (b - a) * tau for a, b in ((w0, w1), (p0, p1), (d0, d1)))
        exact = cell * np.mean(mt.node_losses_W(th, w, p, np.repeat(theta[:, None], tau.size,
                                                                    axis=1)) * d, axis=1)
        ends = mt.node_losses_W(th, np.array([w0, w1]), np.array([p0, p1]),
                                np.repeat(theta[:, None], 2, axis=1))
        mid = mt.node_losses_W(th, np.array([0.5 * (w0 + w1)]), np.array([0.5 * (p0 + p1)]),
                               theta[:, None])[:, 0]
        h, h_next = cell * d0, cell * d1
        simpson = tn.cell_heat_J(theta, ends[:, 0], ends[:, 1], h, h_next, 1.0, mid)
        trapezoid = tn.cell_heat_J(theta, ends[:, 0], ends[:, 1], h, h_next)
        np.testing.assert_allclose(simpson, exact, rtol=2e-3)
        even = (tn.cell_heat_J(theta, ends[:, 0], ends[:, 1], h, h), tn.cell_heat_J(
            theta, ends[:, 0], ends[:, 1], h, h, 1.0, mid))
        assert np.all(even[0] >= even[1] - 1e-9)
        if p0 == -p1:
            assert np.all(trapezoid[4:] > 1.5 * simpson[4:])      # the windings: copper


def test_transmissions_are_types(cfg):
    fgt, cvt = transmission(cfg), transmission(override(cfg, transmission__type="cvt"))
    assert isinstance(fgt, FGT) and isinstance(cvt, CVT)
    assert (fgt.summary_key, cvt.summary_key) == ("gear_ratio", "gear_ratio_max")
    assert fgt.ratio_bounds == (cfg.transmission.fgt.gear_ratio_min,
                                cfg.transmission.fgt.gear_ratio_max)
    fixed = fgt.fixing_ratio(cfg, 3.25)
    assert transmission(fixed).fixed_ratio == 3.25 and transmission(fixed).design_bounds() == (
        3.25, 3.25)
    assert fgt.fixing_ratio(fixed, 3.25) is fixed           # already fixed: the same config
    # the CVT car carries its own mass and efficiency (the FGT's mass is the vehicle's)
    cc = override(cfg, transmission__type="cvt")
    assert cc.mass_kg == cfg.vehicle.mass_kg + cfg.transmission.cvt.extra_mass_kg
    assert cfg.mass_kg == cfg.vehicle.mass_kg
    assert cc.drivetrain_efficiency == cfg.transmission.cvt.efficiency


def test_scenarios_are_types():
    assert list(SCENARIOS) == ["off", "cold-start", "long-run"]
    assert scenario("long-run") is SCENARIOS["long-run"] and str(scenario("off")) == "off"
    with pytest.raises(ValueError, match="allowed: off, cold-start, long-run"):
        scenario("warm")
    with pytest.raises(ValueError, match="no thermal network"):
        problem3_blocks("off")

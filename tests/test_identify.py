"""Identification from the plant and validation of a plan on it (issue 4, first part)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from conftest import run_cli
from lap_planner.core import identify as idf
from lap_planner.core.errors import ConfigError
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import COPPER_COEFF_PERK, NODE_NAMES, POWER_PIECES
from lap_planner.core.scp import solve_lap


@pytest.fixture(scope="module")
def short_trace(cfg, short_track):
    lap = solve_lap(short_track, cfg, "off")
    return idf.run_plant(cfg, idf.duty_cycle(lap.solution, cfg, dt_s=0.5))


def test_duty_cycle_has_a_regenerating_part(cfg, short_track):
    lap = solve_lap(short_track, cfg, "off")
    cyc = idf.duty_cycle(lap.solution, cfg, dt_s=0.5, regeneration_fraction=0.5)
    n_lap = int(np.ceil(lap.solution.lap_time_s / 0.5))
    assert cyc.t_s.size == n_lap + int(0.5 * n_lap)
    assert np.all(cyc.torque_Nm[n_lap:] <= 0) and np.all(np.diff(cyc.t_s) > 0)


def _rmse(cfg, losses, traces):
    return idf.loss_rmse(dataclasses.replace(cfg.thermal, losses=losses), traces)


def test_loss_fits_are_psd_and_close(cfg, short_trace):
    one = idf.fit_losses([short_trace], (0.0,))
    grid = idf.speed_grid([short_trace], 4)
    table = idf.fit_losses([short_trace], grid)
    assert table.speed_grid_radps == grid and grid[0] == short_trace.cycle.omega_radps.min()
    for losses in (one, table):
        for node in NODE_NAMES:
            mats = losses.matrices(node)
            assert np.linalg.eigvalsh(mats).min() >= -1e-9 * max(1.0, np.abs(mats).max()), node
    r_one, r_table = _rmse(cfg, one, [short_trace]), _rmse(cfg, table, [short_trace])
    assert r_one["sf"] < 0.05 and r_one["wd"] < 0.15 and r_one["ew"] < 0.15
    # one Q_i is a table of equal matrices: the table fits at least as well everywhere, and
    # follows the iron losses' fall with the flux in field weakening far better
    for node in NODE_NAMES:
        assert r_table[node] <= r_one[node] + 1e-3, node
    assert r_table["rt"] < 0.6 * r_one["rt"] and r_table["st"] < 0.6 * r_one["st"]


def test_the_power_terms_are_recovered_and_follow_the_plants_copper(cfg, short_trace):
    """A synthetic trace made with known power terms (a speed table with copper's factor) is
    fitted back: the terms within 5 %, the losses within 0.5 %; on the plant's own trace
    the terms take the windings' fits below a quadratic form's (the plant's copper goes as
    |torque|^1.6 below base speed and faster than torque^2 in field weakening)."""
    from conftest import copper_factor, power_shaped, speed_table
    from lap_planner.core.models import motor
    from lap_planner.core.params import NodeTemperatureCoefficients
    grid = idf.speed_grid([short_trace], 3)
    known = power_shaped(copper_factor(speed_table(cfg, grid)), h_W=80.0, quartic_W=120.0)
    cyc = short_trace.cycle
    synthetic = dataclasses.replace(short_trace, losses_W=motor.node_losses_W(
        known.thermal, cyc.omega_radps, short_trace.p_m_W, short_trace.theta_degC))
    copper = NodeTemperatureCoefficients(wd=COPPER_COEFF_PERK, ew=COPPER_COEFF_PERK)
    fitted = idf.fit_losses([synthetic], grid, copper)
    for node in NODE_NAMES:
        np.testing.assert_allclose(fitted.power_coefficients(node),
                                   known.thermal.losses.power_coefficients(node), rtol=0.05,
                                   atol=2.0, err_msg=node)
    assert max(_rmse(cfg, fitted, [synthetic]).values()) < 0.005
    with_terms = _rmse(cfg, idf.fit_losses([short_trace], grid, copper), [short_trace])
    without = _rmse(cfg, idf.fit_losses([short_trace], grid, copper, power_terms=False),
                    [short_trace])
    for node in ("wd", "ew"):
        assert with_terms[node] < 0.7 * without[node], node
    assert all(with_terms[n] <= without[n] + 1e-3 for n in NODE_NAMES)


def test_network_fit_improves_a_wrong_start(cfg, short_trace):
    losses = idf.fit_losses([short_trace], (0.0,))
    th = cfg.thermal
    wrong = dataclasses.replace(
        th, capacity_JpK=dataclasses.replace(th.capacity_JpK, ew=900.0, wd=2500.0),
        conductance_WpK=dataclasses.replace(th.conductance_WpK, wd_ew=20.0))
    fitted, rmse = idf.fit_network(cfg, [short_trace], losses, wrong)
    dt = np.diff(short_trace.cycle.t_s, append=short_trace.cycle.t_s[-1] + 0.5)
    start = tn.simulate(dataclasses.replace(wrong, losses=losses), 1.0, 1.0 / dt,
        short_trace.cycle.omega_radps, short_trace.p_m_W, short_trace.theta_degC[:, 0])[:, :-1]
    rmse_start = np.sqrt(np.mean((start - short_trace.theta_degC) ** 2))
    assert rmse < 0.5 * rmse_start and rmse < 1.5
    # the end-windings' coefficients move back towards the plant's own
    true = cfg.plant.thermal
    assert abs(fitted.capacity_JpK.ew - true.capacity_JpK.ew) < abs(900.0
                                                                    - true.capacity_JpK.ew)


def test_motor_limits_and_battery_fits(cfg):
    lim = idf.fit_motor_limits(cfg)
    assert 250 < lim["max_torque_Nm"] < 350 and lim["power_limit_c2_W"] > 0
    bat = idf.fit_battery(cfg)
    assert bat["loss_alpha_perW"] > 0 and bat["rmse_alpha_b"] < 0.01
    a = bat["poc_slope_WpJ"]
    assert all(x >= y for x, y in zip(a, a[1:]))              # concave, thesis (23)


def test_duty_cycle_with_nan_is_rejected():
    cyc = idf.DutyCycle(t_s=np.array([0.0, 1.0, 2.0]), omega_radps=np.array([1.0, np.nan, 1]),
                        torque_Nm=np.zeros(3))
    with pytest.raises(ConfigError, match=r"omega_radps\[1\] = nan"):
        cyc.check()


def test_validate_on_the_short_track(tmp_path, capsys):
    code, out, err = run_cli(["validate", "--out", tmp_path, "--track", "short", "--thermal",
                              "cold-start", "--dt-s", "0.01"], capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "validation.json").read_text())
    for d in (data, data["driven"]):
        assert set(d["temperature_drift_degC"]) == {"sf", "rt", "pm", "st", "wd", "ew"}
        assert d["battery_drift_pct"] < 1.5
    assert data["driven"]["lap_time_plant_s"] == pytest.approx(data["lap_time_plan_s"],
                                                               rel=0.02)
    assert "duty cycle" in out and "driving the plan" in out
    assert (tmp_path / "validation.png").stat().st_size > 20000


@pytest.mark.slow
def test_identification_reproduces_the_defaults(cfg, le_mans):
    """The default planner parameters are the plant's identification on the Le Mans duty
    cycle sampled every 0.25 s, with one Q_i and appendix B's cycle alone, no temperature
    factor and the network fitted under the fitted losses (docs/identification;
    ``--speed-knots 1 --no-planned-laps --power-pieces 0 --copper-coeff 0 --network-drive
    model``), and the five pieces of (13) ``--power-pieces 5`` fits (of the plant's envelope
    alone). Re-run on a four times shorter cycle
    (sampled every 1 s), it gives them back: the envelope and battery fits exactly (they do
    not depend on the cycle), the network within 35 % per coefficient and the loss models
    within 15 % of the mean loss. (A 3 km lap is too short to identify the air gap: its slow
    mode is not excited in 100 s.)"""
    report, traces, network = idf.identify(le_mans, cfg, dt_s=1.0, speed_knots=1,
                                           planned_laps=False, power_pieces=5,
                                           copper_coeff_perK=0.0, network_drive="model")
    assert len(traces) == 1
    m = report["motor"]
    assert m["max_torque_Nm"] == pytest.approx(cfg.motor.max_torque_Nm, rel=1e-5)
    assert m["power_limit_c1_Nm"] == pytest.approx(cfg.motor.power_limit_c1_Nm, rel=1e-5)
    assert m["power_limit_c2_W"] == pytest.approx(cfg.motor.power_limit_c2_W, rel=1e-5)
    np.testing.assert_allclose(m["power_pieces_c1_Nm"], cfg.motor.power_pieces_c1_Nm, rtol=1e-5)
    np.testing.assert_allclose(m["power_pieces_c2_W"], cfg.motor.power_pieces_c2_W, rtol=1e-5)
    b = report["battery"]
    assert b["loss_alpha_perW"] == pytest.approx(cfg.battery.loss_alpha_perW, rel=1e-5)
    np.testing.assert_allclose(b["poc_slope_WpJ"], cfg.battery.soe.poc_slope_WpJ, rtol=1e-5)
    np.testing.assert_allclose(tn.capacities(network), tn.capacities(cfg.thermal), rtol=0.35)
    for e in idf.EDGE_NAMES:
        assert getattr(network.conductance_WpK, e) == pytest.approx(
            getattr(cfg.thermal.conductance_WpK, e), rel=0.35), e
    assert report["losses"]["speed_grid_radps"] == [0.0]
    for trace in traces:
        mine = idf.fitted_losses_W(network, trace)
        default = idf.fitted_losses_W(cfg.thermal, trace)
        for i, node in enumerate(NODE_NAMES):
            assert np.sqrt(np.mean((mine[i] - default[i]) ** 2)) < (
                0.15 * np.mean(trace.losses_W[i]) + 1), node


@pytest.mark.parametrize("knots", ["0", "33", "two"])
def test_identify_refuses_a_bad_knot_count(tmp_path, capsys, knots):
    code, _, err = run_cli(["identify", "--out", tmp_path, "--track", "short",
                            "--speed-knots", knots], capsys)
    assert code == 2 and "--speed-knots" in err and knots in err and "Traceback" not in err


@pytest.mark.slow
def test_identify_writes_a_loss_table_that_loads_as_config(cfg, tmp_path, capsys):
    code, out, err = run_cli(["identify", "--out", tmp_path, "--track", "short",
                              "--speed-knots", "3"], capsys)
    assert code == 0, err
    report = json.loads((tmp_path / "identification.json").read_text())
    grid = report["losses"]["speed_grid_radps"]
    assert len(grid) == 3 and grid == sorted(grid)
    assert report["duty_cycle"]["planned_laps"] == list(idf.PLANNED_LAPS)
    assert report["duty_cycle"]["points_all"] > report["duty_cycle"]["points"]
    assert "Loss table: Q_i at 3 motor speeds" in out
    # what it writes is a valid config (PSD at every knot once written), and fits the plant
    # within 1.5 times the thesis' own RMSE on every node (one Q_i: rt, st 19 % on Le Mans)
    from lap_planner.core.params import load_config
    table = load_config(tmp_path / "config.yaml")          # the whole config, written
    model = idf.identified_config(cfg, report)
    assert (table.thermal, table.motor) == (model.thermal, model.motor)
    assert table.track.name == "short"                     # what it ran with
    assert table.algorithm.max_iterations == idf.TABLE_ITERATIONS
    assert table.thermal.losses.matrices("ew").shape == (3, 4, 4)
    assert table.thermal.losses.power_shaped
    assert len(table.motor.power_pieces_c1_Nm) == POWER_PIECES
    assert table.thermal.losses.temperature_coeff_perK.ew == COPPER_COEFF_PERK
    for n in NODE_NAMES:
        assert report["loss_rmse"][n] * 100 < 1.5 * idf.THESIS_RMSE_PCT[n], n


@pytest.mark.parametrize("option,value", [("--power-pieces", "-1"), ("--power-pieces", "17"),
                                          ("--power-pieces", "five"), ("--copper-coeff", "-1"),
                                          ("--copper-coeff", "0.5"), ("--copper-coeff", "cu")])
def test_identify_refuses_bad_model_options(tmp_path, capsys, option, value):
    code, _, err = run_cli(["identify", "--out", tmp_path, "--track", "short", option, value],
                           capsys)
    assert code == 2 and option in err and value in err and "Traceback" not in err


@pytest.mark.slow
def test_the_network_fitted_under_the_plants_losses_is_the_plants_network(cfg, le_mans):
    """Driven by the plant's own losses, the fit recovers the plant's capacities and
    conductances (the same topology) within 5 % (the plant integrates its network by explicit
    sub-steps of up to half its stability limit, which at this cycle's 1 s steps moves the
    windings' fast mode; 0.25 s steps give 1.5 %) and its temperatures within 0.05 degC; driven
    by a fitted loss model (the thesis' way) it moves them to absorb that model's error on
    this cycle."""
    lap = solve_lap(le_mans, cfg, "off")
    traces = [idf.run_plant(cfg, idf.duty_cycle(lap.solution, cfg, 1.0, 0.5))]
    plant = cfg.plant.thermal
    net, rmse = idf.fit_network(cfg, traces, cfg.thermal.losses, cfg.thermal, "plant")
    assert rmse < 0.05
    np.testing.assert_allclose(tn.capacities(net), tn.capacities(plant), rtol=0.05)
    for e in idf.EDGE_NAMES:
        assert getattr(net.conductance_WpK, e) == pytest.approx(
            getattr(plant.conductance_WpK, e), rel=0.05), e
    model, _ = idf.fit_network(cfg, traces, cfg.thermal.losses, cfg.thermal, "model")
    assert np.max(np.abs(tn.capacities(model) / tn.capacities(plant) - 1)) > 0.05
    with pytest.raises(ValueError, match="drive"):
        idf.fit_network(cfg, traces, cfg.thermal.losses, cfg.thermal, "both")


def test_identify_from_a_log_refuses_a_missing_or_foreign_file(tmp_path, capsys):
    code, _, err = run_cli(["identify", "--log", tmp_path / "none.mcap", "--out", tmp_path],
                           capsys)
    assert code == 2 and "none.mcap" in err and "no such file" in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log at all" * 10)
    code, _, err = run_cli(["identify", "--log", junk, "--out", tmp_path], capsys)
    assert code == 2 and "junk.mcap" in err and "MCAP" in err and "Traceback" not in err

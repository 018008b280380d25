"""The time-domain reference plant (issue 4, first part): physics checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import override, run_cli
from lap_planner.core.errors import ConfigError
from lap_planner.core.models import thermal as tn
from lap_planner.core.params import Config, from_mapping, to_mapping
from lap_planner.core.plant import Battery, Motor, Plant, ThermalPlant
from lap_planner.core.scp import solve_lap


@pytest.fixture(scope="module")
def motor(cfg):
    return Motor(cfg.plant.motor, cfg.motor.max_speed_radps)


def mtpa_id(m, current):
    """Maximum torque per ampere, by hand: dT/d(angle) = 0 gives
    i_d = (psi_m - sqrt(psi_m^2 + 8 dL^2 I^2)) / (4 dL), dL = L_q - L_d."""
    dl = m.inductance_q_H - m.inductance_d_H
    return (m.flux_linkage_Wb - np.sqrt(m.flux_linkage_Wb ** 2 + 8 * dl ** 2 * current ** 2)) \
        / (4 * dl)


def torque_of(m, i_d, i_q):
    return 1.5 * m.pole_pairs * (m.flux_linkage_Wb * i_q
                                 + (m.inductance_d_H - m.inductance_q_H) * i_d * i_q)


def test_mtpa_and_torque_equation(motor, cfg):
    m = cfg.plant.motor
    current = 300.0
    i_d = mtpa_id(m, current)
    i_q = np.sqrt(current ** 2 - i_d ** 2)
    t = torque_of(m, i_d, i_q)
    pt = motor.operate(t, 50.0)                     # low speed: voltage limit inactive
    step = m.max_current_A / 400
    assert pt.i_d[0] == pytest.approx(i_d, abs=2 * step)
    assert torque_of(m, pt.i_d[0], pt.i_q[0]) == pytest.approx(t, rel=1e-9)
    assert np.hypot(pt.i_d[0], pt.i_q[0]) == pytest.approx(current, rel=2e-3)


def test_envelope_corner_speed(motor, cfg):
    m = cfg.plant.motor
    i_d = mtpa_id(m, m.max_current_A)
    i_q = np.sqrt(m.max_current_A ** 2 - i_d ** 2)
    t_peak = torque_of(m, i_d, i_q)
    psi = np.hypot(m.flux_linkage_Wb + m.inductance_d_H * i_d, m.inductance_q_H * i_q)
    omega_base = m.dc_voltage_V / np.sqrt(3) / (m.pole_pairs * psi)      # by hand
    env = motor.max_torque_Nm(np.array([0.5, 0.97, 1.05, 2.0]) * omega_base)
    assert env[0] == pytest.approx(t_peak, rel=1e-3) and env[1] == pytest.approx(t_peak,
                                                                              rel=1e-3)
    assert env[2] < (1 - 1e-4) * t_peak and env[3] < 0.8 * t_peak
    # field weakening: power keeps rising past the corner, torque falls
    w = np.linspace(1.2, 3.0, 10) * omega_base
    assert np.all(np.diff(motor.max_torque_Nm(w)) < 0)


def test_loss_map_hand_points(motor, cfg):
    m = cfg.plant.motor
    zero = motor.operate(0.0, 0.0, 20.0, 20.0)
    np.testing.assert_allclose(zero.losses_W[:, 0], 0.0, atol=1e-9)
    omega, t, th_wd, th_ew = 400.0, 120.0, 100.0, 150.0
    pt = motor.operate(t, omega, th_wd, th_ew)
    i2 = pt.i_d[0] ** 2 + pt.i_q[0] ** 2
    k_ac = 1 + (m.ac_factor_at_max_speed - 1) * (omega / cfg.motor.max_speed_radps) ** 2
    r = lambda th: m.resistance_20C_Ohm * (1 + m.copper_temperature_coeff_perK * (th - 20))  # noqa
    copper_wd = 1.5 * k_ac * i2 * r(th_wd) * (1 - m.end_winding_copper_fraction)
    copper_ew = 1.5 * k_ac * i2 * r(th_ew) * m.end_winding_copper_fraction
    f = m.pole_pairs * omega / (2 * np.pi)
    iron = (m.stator_hysteresis_WpHz * f + m.stator_eddy_WpHz2 * f ** 2) \
        * (pt.flux_Wb[0] / m.flux_linkage_Wb) ** 2
    expect = [m.bearing_friction_Nm * omega + m.windage_Ws3 * omega ** 3,
              m.rotor_iron_fraction * iron,
              m.magnet_eddy_WpHz2 * f ** 2 * (1 + i2 / m.max_current_A ** 2),
              iron, copper_wd, copper_ew]
    np.testing.assert_allclose(pt.losses_W[:, 0], expect, rtol=1e-12)
    # hotter copper, more loss; the total is a few per cent of the power
    hotter = motor.operate(t, omega, th_wd + 50, th_ew + 50)
    assert hotter.losses_W[4, 0] > pt.losses_W[4, 0]
    assert 0.01 < pt.losses_W[:, 0].sum() / (t * omega) < 0.15


def test_thermal_steady_state_by_hand(cfg):
    th = ThermalPlant(cfg)
    losses = np.array([50.0, 80.0, 40.0, 600.0, 900.0, 400.0])
    steady = tn.steady_state_degC(cfg.plant.thermal, losses)
    k = cfg.plant.thermal.conductance_WpK
    assert steady[3] == pytest.approx(cfg.plant.thermal.coolant_temperature_degC
                                      + losses.sum() / k.st_inf)
    theta = np.full(6, cfg.plant.thermal.coolant_temperature_degC)
    dt = 0.5 * th.max_stable_step_s()
    dt = min(dt, 1.0)
    for _ in range(int(20000 / dt)):
        theta = theta + dt * th.derivative(theta, losses)
    np.testing.assert_allclose(theta, steady, atol=1e-3)
    warm = ThermalPlant(override(cfg, plant__coolant_convection_coeff_perK=0.01))
    hot = np.array(steady)
    assert warm.derivative(hot, losses)[3] < 0        # better convection cools the stator


def test_battery_current_solves_the_circuit(cfg):
    bat = Battery(cfg)
    e, p_b = 30e6, 250e3
    p_i = bat.internal_power_W(p_b, e)
    u, r = bat.ocv_V(e), cfg.plant.battery.internal_resistance_Ohm
    current = p_i / u
    assert u * current - r * current ** 2 == pytest.approx(p_b, rel=1e-12)
    assert bat.open_circuit_power_W(0.0) < bat.open_circuit_power_W(cfg.plant.battery.capacity_J)
    assert bat.internal_power_W(-100e3, e) > -100e3             # regeneration loses too


def test_vehicle_energy_conservation_and_vmax(cfg, short_track):
    lap = solve_lap(short_track, cfg, "off")
    p = lap.solution.profile
    run = Plant(cfg).drive(short_track, p.v_max_mps, p.s_m, p.F_m_N, p.gamma, p.v_mps, 0.01,
                           np.full(6, 60.0), cfg.battery.energy_budget_J)
    ke = 0.5 * cfg.mass_kg * (run.v_mps[-1] ** 2 - run.v_mps[0] ** 2)
    assert run.work_J == pytest.approx(ke, rel=1e-9, abs=1e-6)
    vmax = np.interp(run.s_m % short_track.length_m, p.s_m, p.v_max_mps)
    assert np.all(run.v_mps <= vmax + 0.05)
    assert run.lap_time_s == pytest.approx(lap.solution.lap_time_s, rel=0.02)
    assert run.E_b_J[-1] < run.E_b_J[0]


def test_the_driver_brakes_to_its_target_only_where_the_command_does_not_drive(cfg):
    """Where the command does not drive, the driver brakes with brake_gain * m * (v - v_ref)
    when faster than its target (the step reports that force times its mean speed) and not
    under it; where the command drives it never brakes against the motor, but v_max holds."""
    from lap_planner.core.plant import PlantState
    plant, m, dt = Plant(cfg), cfg.mass_kg, 0.01

    def step(v_ref, force=0.0, v_max=90.0):
        st = PlantState(t_s=0.0, s_m=0.0, v_mps=50.0, theta_degC=np.full(6, 60.0),
                        energy_J=cfg.battery.energy_budget_J)
        out = plant.step(st, force, 3.0, v_ref, lambda s: v_max, 0.0, dt)
        return out, st.v_mps

    out, v_next = step(30.0)
    assert out.brake_W == pytest.approx(5.0 * m * 20.0 * 0.5 * (50.0 + v_next), rel=1e-12)
    assert step(60.0)[0].brake_W == 0.0
    # where the command drives, its target speed is no limit: no braking against the motor
    driving, v_driving = step(30.0, force=2000.0)
    assert driving.brake_W == 0.0 and driving.torque_Nm > 0 and v_driving > v_next
    # but v_max is: the car is held at it whatever the command
    held, v_held = step(30.0, force=2000.0, v_max=50.0)
    assert v_held == pytest.approx(50.0) and held.brake_W > 0


@pytest.mark.parametrize("field,value,match", [
    ("resistance_20C_Ohm", -0.01, r"plant.motor.resistance_20C_Ohm = -0.01"),
    ("inductance_q_H", 1e-4, r"above plant.motor.inductance_d_H"),
])
def test_bad_plant_config(field, value, match):
    data = to_mapping(Config())
    data["plant"]["motor"][field] = value
    with pytest.raises(ConfigError, match=match):
        from_mapping(Config, data, "plant.yaml")


def test_bad_plant_config_cli(tmp_path, capsys):
    from conftest import default_yaml_data, write_yaml
    data = default_yaml_data()
    data["/**"]["ros__parameters"]["plant"]["battery"]["cell_ocv_V"] = [3.0, 2.9]
    f = write_yaml(tmp_path / "p.yaml", data)
    code, _, err = run_cli(["solve", "--out", tmp_path, "--config", f], capsys)
    assert code == 2 and "plant.battery.cell_ocv_V" in err and len(err.strip().splitlines()) == 1


def test_plant_thermal_is_its_own(cfg):
    changed = dataclasses.replace(cfg.plant.thermal, coolant_temperature_degC=40.0)
    assert ThermalPlant(dataclasses.replace(cfg, plant=dataclasses.replace(
        cfg.plant, thermal=changed))).b[3] == pytest.approx(40.0 * changed.conductance_WpK.st_inf)


def test_loss_scale_scales_the_plants_losses_and_nothing_else(cfg):
    """``plant.loss_scale``: the plant's own node losses (and the battery power they draw)
    scaled; the motor model the identification fits is the same."""
    from lap_planner.core.plant import PlantState
    hot = override(cfg, plant__loss_scale__ew=1.15, plant__loss_scale__pm=1.15)
    outs = []
    for c in (cfg, hot):
        st = PlantState(t_s=0.0, s_m=0.0, v_mps=50.0, theta_degC=np.full(6, 80.0),
                        energy_J=c.battery.energy_budget_J)
        outs.append((Plant(c).step(st, 5000.0, 3.0, 60.0, lambda s: 90.0, 0.0, 0.01), st))
    (cold, s0), (warm, s1) = outs
    np.testing.assert_allclose(warm.losses_W / cold.losses_W, [1, 1, 1.15, 1, 1, 1.15],
                               rtol=1e-12)
    extra = cfg.motor.count * (warm.losses_W - cold.losses_W).sum()
    assert warm.P_b_W - cold.P_b_W == pytest.approx(extra, rel=1e-9)
    assert s1.theta_degC[5] > s0.theta_degC[5] and s1.theta_degC[2] > s0.theta_degC[2]
    a = Motor(cfg.plant.motor, cfg.motor.max_speed_radps).operate(200.0, 500.0)
    b = Motor(hot.plant.motor, hot.motor.max_speed_radps).operate(200.0, 500.0)
    np.testing.assert_array_equal(a.losses_W, b.losses_W)

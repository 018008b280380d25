"""The closed-loop simulation core (core.simulation): laps, energy per lap, sensors, noise,
faults and the safe driver, without ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import override
from lap_planner.core.faults import Fault, FaultSchedule
from lap_planner.core.receding import Replanner
from lap_planner.core.signals import command_at
from lap_planner.core.simulation import Simulation
from lap_planner.core.track import load_track


@pytest.fixture(scope="module")
def short_cfg(cfg):
    return override(cfg, track__name="short", planner__ds_m=30.0)


@pytest.fixture(scope="module")
def reference(short_cfg):
    r = Replanner(short_cfg)
    return r, r.reference()


def drive(sim, planner, plan, seconds):
    outputs = []
    while sim.state.t_s < seconds:
        outputs.append(sim.step(command_at(planner.cfg, plan, sim.lap_position_m)))
    return outputs


def test_following_the_reference_laps_near_its_time(short_cfg, reference):
    planner, plan = reference
    sim = Simulation(short_cfg, load_track("short", 10.0))
    while sim.completed_laps < 2:
        sim.step(command_at(planner.cfg, plan, sim.lap_position_m))
    lap1, lap2 = sim.laps
    # lap 1 starts rolling at 40 m/s; lap 2 is a flying lap on the plant, within 2 % of the plan
    assert lap1.lap_time_s > lap2.lap_time_s
    assert abs(lap2.lap_time_s / plan.lap_time_s - 1) < 0.02
    # each lap starts with the allocation: the energy used is what the lap took
    assert 5e6 < lap2.energy_used_J < short_cfg.battery.energy_budget_J
    assert sim.state.energy_J > short_cfg.battery.energy_budget_J - lap2.energy_used_J
    assert sim.fallback_steps == 0


def test_sensor_rates_follow_the_configuration(short_cfg, reference):
    planner, plan = reference
    sim = Simulation(short_cfg, load_track("short", 10.0))
    out = drive(sim, planner, plan, 10.0)
    assert sum(o.clock for o in out) == pytest.approx(1000, abs=1)
    assert sum(o.position is not None for o in out) == pytest.approx(500, abs=1)
    assert sum(o.battery is not None for o in out) == pytest.approx(100, abs=1)
    assert sum(len(o.temperatures) for o in out) == pytest.approx(600, abs=6)


def test_noise_is_seeded(short_cfg, reference):
    planner, plan = reference
    noisy = override(short_cfg, simulator__temperature_noise_degC=0.5,
                     simulator__position_noise_m=0.3)

    def readings(cfg):
        sim = Simulation(cfg, load_track("short", 10.0))
        out = drive(sim, planner, plan, 3.0)
        return [t.degC for o in out for t in o.temperatures] + [
            o.position.s_m for o in out if o.position]

    a, b = readings(noisy), readings(noisy)
    c = readings(override(noisy, simulator__noise_seed=7))
    assert a == b and a != c
    clean = readings(short_cfg)
    spread = np.std(np.array(a[:60]) - np.array(clean[:60]))
    assert 0.3 < spread < 0.7                        # the configured 0.5 degC


def test_injected_faults(short_cfg, reference):
    planner, plan = reference
    faults = FaultSchedule(tuple(Fault(kind, at_s=1.0, duration_s=1.0) for kind in
                                 ("nan_temperature", "battery_stale", "position_jump")))
    sim = Simulation(short_cfg, load_track("short", 10.0), faults)
    out = drive(sim, planner, plan, 3.0)
    during = [o for o in out if o.position and 1.05 < o.position.stamp_s < 1.95]
    after = [o for o in out if o.position and o.position.stamp_s > 2.05]
    assert not any(o.battery for o in out if o.position and 1.05 < o.position.stamp_s < 1.95)
    assert any(o.battery for o in after)
    pm = [t.degC for o in out for t in o.temperatures if t.node == "pm" and 1.05 < t.stamp_s < 1.95]
    assert pm and all(math.isnan(x) for x in pm)
    length = sim.track.length_m
    behind = (sim.lap_position_m - during[-1].position.s_m) % length
    moved = (sim.lap_position_m - after[0].position.s_m) % length  # from then until now
    assert 100 < behind - moved < 200                  # reported 150 m behind


def test_a_solver_fault_fails_the_solves_that_run_during_it():
    """A replan that began before a solver fault and ends in or after it fails as well as
    one that begins in it; one wholly before or after does not."""
    faults = FaultSchedule((Fault("solver_failure", at_s=10.0, duration_s=3.0),))
    assert faults.active("solver_failure", 10.0) and not faults.active("solver_failure", 13.0)
    for start, end in ((9.0, 10.0), (9.0, 14.0), (11.0, 12.0), (12.9, 20.0)):
        assert faults.during("solver_failure", start, end), (start, end)
    for start, end in ((5.0, 9.99), (13.0, 15.0)):
        assert faults.during("solver_failure", start, end) is None, (start, end)
    assert faults.during("nan_temperature", 9.0, 14.0) is None


def test_safe_driver_without_setpoints(short_cfg):
    sim = Simulation(short_cfg, load_track("short", 10.0))
    for _ in range(3000):                              # 30 s with no setpoint at all
        sim.step(None)
        assert sim.state.v_mps <= sim.v_max_at(sim.state.s_m) + 1e-6
    assert sim.fallback_steps == 3000 and sim.fallback_starts_s == [0.0]
    assert sim.state.s_m > 500                         # it keeps driving, slowly

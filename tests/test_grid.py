"""Non-uniform grids: a cell length per node flows through the track, Problem 2, Algorithm 1
and the thermal re-simulation (``Track.cell_m``, ``Track.on_grid``)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import run_cli
from lap_planner.core import grid as gr
from lap_planner.core.models import thermal as tn
from lap_planner.core.ocp import solve_problem2
from lap_planner.core.optimality import network_residual_J
from lap_planner.core.scp import reintegrate, solve_lap
from lap_planner.core.track import cornering_speed, load_track


def test_a_chicane_keeps_its_corner_at_any_spacing(tmp_path, cfg):
    """A symmetric S (left then right, same radius and length): a node whose cell holds both
    halves has zero mean curvature but must keep the radius (it once lost the corner)."""
    path = tmp_path / "chicane.yaml"
    path.write_text("name: chicane\nsegments:\n"
                    "  - {type: straight, length_m: 700}\n"
                    "  - {type: arc, radius_m: 60, length_m: 30, direction: left}\n"
                    "  - {type: arc, radius_m: 60, length_m: 30, direction: right}\n"
                    "  - {type: straight, length_m: 700}\n"
                    "  - {type: arc, radius_m: 229.18, angle_deg: 180, direction: left}\n"
                    "  - {type: straight, length_m: 60}\n"
                    "  - {type: arc, radius_m: 229.18, angle_deg: 180, direction: left}\n")
    corner = float(cornering_speed(np.array([1 / 60]), cfg.vehicle, cfg.mass_kg)[0])
    for ds in (10.0, 20.0, 30.0, 60.0, 37.0):
        track = load_track(str(path), ds)
        assert np.max(np.abs(track.curvature_1pm)) == pytest.approx(1 / 60), ds
        assert track.v_max_mps(cfg.vehicle, cfg.mass_kg).min() == pytest.approx(corner), ds


def test_any_grid_is_sampled_by_the_rule_of_the_uniform_one(le_mans):
    """``on_grid`` at the uniform nodes is the uniform grid; on other nodes each node takes the
    largest |kappa| of its stretch (midpoint to midpoint), so that no corner is lost."""
    same = le_mans.on_grid(le_mans.s_m)
    np.testing.assert_array_equal(same.curvature_1pm, le_mans.curvature_1pm)
    np.testing.assert_array_equal(same.grade_rad, le_mans.grade_rad)
    keep = np.concatenate([[0], np.sort(np.random.default_rng(3).choice(
        np.arange(1, le_mans.n_points), 300, replace=False))])
    coarse = le_mans.on_grid(le_mans.s_m[keep])
    assert coarse.n_points == keep.size and not coarse.uniform and le_mans.uniform
    assert coarse.cell_m.sum() == pytest.approx(le_mans.length_m)
    assert np.max(np.abs(coarse.curvature_1pm)) == pytest.approx(
        np.max(np.abs(le_mans.curvature_1pm)))
    geo = le_mans.geometry
    lo = coarse.s_m - 0.5 * np.roll(coarse.cell_m, 1)
    hi = coarse.s_m + 0.5 * coarse.cell_m
    for k in range(1, coarse.n_points):
        inside = (geo.s_m >= lo[k] - 1e-9) & (geo.s_m < hi[k] - 1e-9)
        assert abs(coarse.curvature_1pm[k]) == np.max(np.abs(geo.curvature_1pm[inside]))
    for bad in ([1.0, 2.0, 3.0, 4.0], [0.0, 20.0, 20.0, 50.0], [0.0, 10.0, 20.0],
                [0.0, 10.0, 20.0, le_mans.length_m]):
        with pytest.raises(ValueError):
            le_mans.on_grid(np.array(bad))


def test_the_network_keeps_a_steady_state_on_any_cells(cfg):
    """Constant speed and power from the steady state: the trapezoid stays there exactly,
    whatever the cell lengths (each cell's time is its length over the speed)."""
    th, n = cfg.thermal, 50
    v, w, p = np.full(n, 60.0), np.full(n, 900.0), np.full(n, 60e3)
    loss = tn.loss_polynomial(th, w[:1], p[:1])
    theta = np.full(6, 100.0)
    for _ in range(200):                 # the steady state of the windings' own losses
        theta = tn.steady_state_degC(th, tn.polynomial_losses(loss[:, :, 0], theta)[0])
    cells = np.random.default_rng(1).uniform(1.0, 300.0, n)
    out = tn.simulate(th, cells, v, w, p, theta)
    np.testing.assert_allclose(out, np.repeat(theta[:, None], n + 1, axis=1), atol=1e-6)


def constant_stretches(track, profile, tol_mps=1e-4, max_cell_m=200.0):
    """Nodes to keep: a node absorbs the next ones while speed and force stay constant."""
    v, f, s = profile.v_mps, profile.F_m_N, track.s_m
    keep, i = [0], 0
    while i < track.n_points:
        j = i + 1
        while (j < track.n_points - 1 and s[j + 1] - s[i] <= max_cell_m
               and np.ptp(v[i:j + 2]) < tol_mps and np.ptp(f[i:j + 2]) < 1e-3 * abs(f).max()):
            j += 1
        if j < track.n_points:
            keep.append(j)
        i = j
    return np.asarray(keep)


@pytest.fixture(scope="module")
def merged(short_track, cfg):
    """The short track with its steady stretches (top speed, constant-radius arcs at the
    cornering limit) merged into long cells."""
    uniform = solve_problem2(short_track, cfg)
    keep = constant_stretches(short_track, uniform.profile)
    return uniform, short_track.on_grid(short_track.s_m[keep]), keep


def test_problem2_is_the_same_lap_on_a_grid_with_merged_steady_stretches(merged, cfg):
    uniform, coarse, keep = merged
    assert coarse.cell_m.max() >= 50.0 and coarse.n_points < 0.9 * uniform.profile.s_m.size
    sol = solve_problem2(coarse, cfg)
    assert sol.lap_time_s == pytest.approx(uniform.lap_time_s, rel=1e-6)
    np.testing.assert_allclose(sol.profile.v_mps, uniform.profile.v_mps[keep], rtol=1e-4)
    assert sol.energy_used_J == pytest.approx(uniform.energy_used_J, rel=1e-4)
    assert sol.profile.t_s[-1] + sol.profile.dt_s[-1] == pytest.approx(sol.lap_time_s)


def test_algorithm1_on_a_non_uniform_grid_solves_the_network_it_states(merged, short_track,
                                                                       cfg):
    """Cold start on the merged grid: the plan satisfies (17) with each cell's own time, is the
    uniform grid's lap, and its temperatures are those of the network integrated on a uniform
    1 m grid along it (the long cells are stepped as long as they are)."""
    _, coarse, keep = merged
    r = solve_lap(coarse, cfg, "cold-start")
    ref = solve_lap(short_track, cfg, "cold-start")
    assert r.converged and ref.converged
    assert np.max(np.abs(network_residual_J(r.solution.profile, cfg))) < 1.0     # [J] a step
    assert r.solution.lap_time_s == pytest.approx(ref.solution.lap_time_s, rel=1e-5)
    fine = reintegrate(coarse, cfg, r, "linear")
    np.testing.assert_allclose(r.temperatures_degC, fine, atol=0.3)


def test_reintegration_reads_the_plan_both_ways_from_its_start(short_track, cfg):
    """``reintegrate`` starts where the plan starts, gives every node and the line, reads a
    plan whose force swings differently held and linear (the reading is not ignored), agrees
    with the reported temperatures when linear, and refuses a reading it does not know."""
    r = solve_lap(short_track, cfg, "cold-start")
    held, linear = (reintegrate(short_track, cfg, r, k) for k in ("held", "linear"))
    assert held.shape == linear.shape == r.temperatures_degC.shape
    np.testing.assert_allclose(held[:, 0], r.temperatures_degC[:, 0])
    assert np.max(np.abs(held - linear)) > 1.0                      # end-windings [degC]
    assert np.max(np.abs(linear - r.temperatures_degC)) < 0.3
    with pytest.raises(ValueError, match="allowed: held, linear"):
        reintegrate(short_track, cfg, r, "cubic")


def test_an_adaptive_grid_keeps_what_its_rules_allow(short_track):
    """``kept_nodes``: a run merges while the force stays within its tolerance, the lethargy
    costs under its tolerance and the cell under its length; a step of the force is kept."""
    n = short_track.n_points
    flat = gr.kept_nodes(short_track, np.full(n, 1000.0), np.full(n, 0.02), 60.0)
    assert flat[0] == 0 and np.all(np.diff(flat) > 0)
    assert np.max(np.diff(np.append(short_track.s_m[flat], short_track.length_m))) \
        <= gr.MAX_CELL_M + 1e-9
    assert flat.size < n / 10                # nothing changes: cells as long as allowed
    step = np.where(np.arange(n) < 137, 1000.0, -1000.0)
    assert 137 in gr.kept_nodes(short_track, step, np.full(n, 0.02), 60.0)
    ramp = 0.02 + 0.01 * (np.arange(n) % 2)  # the lethargy alternating: every node kept
    assert gr.kept_nodes(short_track, np.full(n, 1000.0), ramp, 60.0).size == n


@pytest.mark.slow
def test_an_adaptive_grid_holds_the_uniform_lap_and_its_limits(short_track, cfg):
    """Refine and re-solve on the short track's long run: a subset of the uniform nodes,
    fewer of them, the uniform lap to 1e-4, the plan's temperatures within 0.5 degC of a 1 m
    integration of it (inputs linear) and every limit held there."""
    uniform = gr.GRIDS["uniform"].solve(short_track, cfg, "long-run")
    adaptive = gr.GRIDS["adaptive"].solve(short_track, cfg, "long-run")
    g = adaptive.track
    assert np.all(np.isin(np.round(g.s_m, 6), np.round(short_track.s_m, 6)))
    assert g.n_points == adaptive.nodes_per_round[-1] < short_track.n_points and not g.uniform
    assert adaptive.result.converged
    assert adaptive.result.solution.lap_time_s == pytest.approx(
        uniform.result.solution.lap_time_s, rel=1e-4)
    fine = reintegrate(g, cfg, adaptive.result, "linear")
    assert np.max(np.abs(fine - adaptive.result.temperatures_degC)) < 0.5
    assert np.all(fine.max(axis=1) <= tn.limits_degC(cfg.thermal))
    # its wall time is the whole refinement's: at least the last round's own solves
    assert adaptive.result.wall_time_s >= sum(h.solve_time_s for h in adaptive.result.history)


def test_solve_on_an_adaptive_grid_says_so(tmp_path, capsys):
    """``solve --grid adaptive`` writes its grid into summary.json and the profile at its
    nodes; a grid that is not one of the two exits 2 with one line."""
    code, out, err = run_cli(["solve", "--out", tmp_path, "--track", "short", "--ds-m", "20",
                              "--grid", "adaptive"], capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["grid"]["kind"] == "adaptive" and data["track"]["grid"] == "non-uniform"
    assert data["track"]["n_points"] == data["grid"]["nodes_per_round"][-1] < 150
    with open(tmp_path / "profile.csv") as f:
        assert sum(1 for _ in csv.DictReader(f)) == data["track"]["n_points"]
    assert "rounds on" in out
    code, out, err = run_cli(["solve", "--out", tmp_path, "--grid", "coarse"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--grid" in err

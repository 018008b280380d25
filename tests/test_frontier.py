"""`lap-planner frontier`: the lap time against the energy per lap, or against a node's
limit. Its slope between neighbouring points equals the mean of their sensitivities (the
bound's multiplier in Problem 1, the dual in Problem 2): exact for a lap time quadratic
between the two."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from conftest import run_cli
from lap_planner.core.frontier import EnergyAxis, FrontierPoint, LimitAxis, frontier, slopes
from lap_planner.report.files import frontier_columns


ENERGY = EnergyAxis()


def read_frontier(path, axis=ENERGY) -> list[FrontierPoint]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    value, _, price = frontier_columns(axis)[:3]
    assert tuple(rows[0]) == frontier_columns(axis)
    number = lambda v: float(v) if v else None          # noqa: E731
    return [FrontierPoint(value=float(r[value]), status=r["status"],
                          lap_time_s=number(r["lap_time_s"]),
                          energy_used_J=number(r["energy_used_J"]), price=number(r[price]),
                          source=r["source"], iterations=int(r["iterations"]),
                          reason=r["reason"]) for r in rows]


@pytest.mark.slow
def test_the_frontiers_slope_is_its_sensitivity(tmp_path, capsys):
    code, out, err = run_cli(["frontier", "--out", tmp_path, "--track", "short",
                              "--thermal", "long-run", "--energy-mj", "6:9:4"], capsys)
    assert code == 0, err
    assert "4 of 4 points solved" in out and "frontier 4/4" in err
    points = read_frontier(tmp_path / "frontier.csv")
    assert [p.value for p in points] == [6e6, 7e6, 8e6, 9e6]
    assert all(p.status == "ok" and p.source == "problem1" for p in points)
    laps = np.array([p.lap_time_s for p in points])
    assert np.all(np.diff(laps) <= 1e-6)                  # more energy is never slower
    # where the energy binds (6-8 MJ: the lap takes 8.9 MJ when it may) the slope is the
    # sensitivity; where it does not, both are 0
    for _, slope, sens in slopes(points, 1e6)[:2]:
        assert slope < -0.3 and slope == pytest.approx(sens, rel=0.03)
    assert points[-1].price == 0.0                        # 9 MJ: the budget does not bind
    assert points[-1].energy_used_J < 9e6
    assert (tmp_path / "frontier.png").read_bytes()[:4] == b"\x89PNG"


def test_infeasible_budgets_are_reported_and_the_rest_solved(tmp_path, capsys):
    code, out, err = run_cli(["frontier", "--out", tmp_path, "--track", "short",
                              "--thermal", "off", "--energy-mj", "0.1:9:3"], capsys)
    assert code == 0, err
    points = read_frontier(tmp_path / "frontier.csv")
    assert [p.status for p in points] == ["infeasible", "ok", "ok"]
    assert points[0].lap_time_s is None and "energy budget" in points[0].reason
    assert all(p.source == "problem2" for p in points[1:])
    _, slope, sens = slopes(points, 1e6)[0]
    assert slope < 0 and sens < 0                      # 4.55 to 9 MJ: far from quadratic
    # no budget feasible: exit 3, the file still written
    code, _, err = run_cli(["frontier", "--out", tmp_path / "none", "--track", "short",
                            "--thermal", "off", "--energy-mj", "0.1:0.2:2"], capsys)
    assert code == 3 and "no point" in err
    assert [p.status for p in read_frontier(tmp_path / "none" / "frontier.csv")] == [
        "infeasible"] * 2


@pytest.mark.parametrize("span", ["5:3:4", "1:2", "a:b:c", "1:2:1", "0:5:3", "1:5:9999"])
def test_a_bad_span_exits_2_before_writing(tmp_path, capsys, span):
    code, _, err = run_cli(["frontier", "--out", tmp_path / "o", "--track", "short",
                            "--energy-mj", span], capsys)
    assert code == 2 and "--energy-mj" in err and span in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_the_magnet_limits_frontier_has_its_sensitivity_as_slope(tmp_path, capsys):
    code, out, err = run_cli(["frontier", "--out", tmp_path, "--track", "short",
                              "--thermal", "long-run", "--limit-degC", "pm=110:125:4"], capsys)
    assert code == 0, err
    points = read_frontier(tmp_path / "frontier.csv", LimitAxis("pm"))
    assert [p.value for p in points] == [110.0, 115.0, 120.0, 125.0]
    assert all(p.status == "ok" and p.source == "problem1" for p in points)
    assert np.all(np.diff([p.lap_time_s for p in points]) <= 1e-6)   # hotter: never slower
    for _, slope, price in slopes(points):
        assert slope < 0 and slope == pytest.approx(price, rel=0.05)


def test_a_bad_limit_frontier_exits_2(tmp_path, capsys):
    for args, said in ((["--limit-degC", "magnet=110:120:3"], "NODE"),
                       (["--limit-degC", "pm=120:110:3"], "A:B:N"),
                       (["--limit-degC", "pm=110:120:3", "--thermal", "off"], "cold-start")):
        code, _, err = run_cli(["frontier", "--out", tmp_path / "o", "--track", "short",
                                *args], capsys)
        assert code == 2 and "--limit-degC" in err and said in err, err
        assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.parametrize("axis, values", [(ENERGY, (10e6, 9.3e6)),        # the lap takes 8.9 MJ
                                          (LimitAxis("sf"), (170.0, 150.0))])  # sf under 100
def test_a_point_whose_neighbours_bound_did_not_bind_is_its_neighbours_lap(
        cfg, short_track, axis, values):
    """Below a bound that does not bind, the neighbour's lap is carried over without a solve
    (its battery run again from the new budget): as fast as, and within what the battery's
    state of energy moves of, the same point solved alone from its own Algorithm 1."""
    first, carried = frontier(short_track, cfg, "long-run", axis, values)
    (alone,) = frontier(short_track, cfg, "long-run", axis, values[1:])
    assert (first.source, carried.source, alone.source) == ("problem1", "carried", "problem1")
    assert carried.iterations == 0 and first.price == carried.price == alone.price == 0.0
    assert carried.lap_time_s == pytest.approx(first.lap_time_s, abs=1e-9)
    # never slower than the point solved alone; equal to IPOPT's tolerance (alone: 2.5e-5 s
    # slower on the energy axis, a point of the same optimum where IPOPT stopped)
    assert carried.lap_time_s <= alone.lap_time_s + 1e-6
    assert carried.lap_time_s == pytest.approx(alone.lap_time_s, abs=1e-4)
    assert carried.energy_used_J == pytest.approx(alone.energy_used_J, rel=1e-4)


def test_a_lap_that_breaks_the_tighter_bound_is_not_carried(cfg, short_track):
    """The 9 MJ lap takes 8.9 MJ: with 8 MJ its battery runs out, so it is not carried."""
    from lap_planner.core.nlp import Problem1
    from lap_planner.core.params import with_overrides
    from lap_planner.core.scp import solve_lap
    at9 = with_overrides(cfg, {"battery.energy_budget_J": 9e6})
    lap = solve_lap(short_track, at9, "long-run")
    problem = Problem1(short_track, at9, "long-run",
                       short_track.v_max_mps(at9.vehicle, at9.mass_kg),
                       averaged=lap.solution.profile.averaged)
    x = problem.solve(problem.start_from(lap.solution)).x      # Problem 1's own 9 MJ lap
    kept = problem.carried(x)
    assert kept is not None and problem.max_violation(kept) <= 1e-6
    problem.set_bounds(with_overrides(cfg, {"battery.energy_budget_J": 8e6}))
    assert problem.carried(x) is None

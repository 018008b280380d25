"""`lap-planner sweep`: the design, the same lap times as single solves, failed points recorded,
a killed sweep resumed, and the same sweep on a Dask LocalCluster bound to 127.0.0.1."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import LOOPBACK, listening
from lap_planner.cli import main
from lap_planner.core import sweep as sw
from lap_planner.core.errors import ConfigError
from lap_planner.core.models.scenario import SCENARIOS
from lap_planner.core.params import with_overrides
from lap_planner.core.scp import solve_lap
from lap_planner.core.track import load_track

ENERGY = "battery.energy_budget_J"
RATIO = "transmission.fgt.gear_ratio"
# 64 points on the short track: 16 budgets (2.2-5.2 MJ) x 4 fixed ratios, thermal off
GRID = [f"--set={ENERGY}=2.2e6:5.2e6:16", f"--set={RATIO}=2.0,2.3,2.6,2.9"]


def rows_of(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_axes_grid_and_random_design():
    a = sw.parse_axis("battery.energy_budget_J=3e7,4e7")
    assert a.values == (3e7, 4e7) and a.span is None
    b = sw.parse_axis("transmission.type=fgt,cvt")
    assert b.values == ("fgt", "cvt")
    c = sw.parse_axis("motor.count=1:3:3")
    assert c.values == (1.0, 2.0, 3.0) and c.span == (1.0, 3.0, 3)
    points = sw.grid([a, b])
    assert len(points) == 4 and {p["transmission.type"] for p in points} == {"fgt", "cvt"}
    assert len({sw.point_id(p) for p in points}) == 4
    rnd = sw.random_design([a, c], 50, seed=3)
    assert rnd == sw.random_design([a, c], 50, seed=3) and len(rnd) == 50
    assert all(p[a.key] in a.values and 1.0 <= p[c.key] <= 3.0 for p in rnd)
    for bad in ("energy", "x=", "k=1,1", "k=3:1:4", "k=1:2", "k=1:2:x", "k=nan"):
        with pytest.raises(ConfigError, match="--set"):
            sw.parse_axis(bad)


def test_a_switch_is_written_as_the_config_file_writes_it(cfg):
    """true/false as in the YAML (and True/False as results.csv writes them) are switches."""
    axis = sw.parse_axis("planner.thermal_derate=false,true")
    assert axis.values == (False, True)
    assert sw.parse_value("False") is False and sw.parse_value("fgt") == "fgt"
    sw.check_axes(cfg, [axis])                   # a valid value of a boolean setting


def test_unknown_key_or_value_is_refused_before_any_solve(cfg):
    with pytest.raises(ConfigError, match="no_such"):
        sw.check_axes(cfg, [sw.parse_axis("battery.no_such=1,2")])
    with pytest.raises(ConfigError, match="energy_budget_J"):
        sw.check_axes(cfg, [sw.parse_axis(f"{ENERGY}=-1,2e6")])
    with pytest.raises(ConfigError, match="twice"):
        sw.check_axes(cfg, [sw.parse_axis(f"{ENERGY}=1e6"), sw.parse_axis(f"{ENERGY}=2e6")])


def test_pareto_front():
    costs = np.array([[1.0, 5.0], [2.0, 3.0], [3.0, 3.0], [4.0, 1.0], [2.0, 3.0 + 1e-9],
                      [np.nan, 0.0]])
    # [3, 3] is dominated by [2, 3]; the two equal ones (to 1e-6) both stay; NaN never
    assert sw.pareto(costs).tolist() == [True, True, False, True, True, False]


def test_bad_command_lines_exit_2(tmp_path, capsys):
    assert main(["sweep", "--out", str(tmp_path / "a"), "--set", "battery.nope=1"]) == 2
    assert "battery.nope" in capsys.readouterr().err
    assert main(["sweep", "--out", str(tmp_path / "a"), "--set", "k"]) == 2
    assert main(["sweep", "--out", str(tmp_path / "a"), "--set", f"{ENERGY}=3e6",
                 "--workers", "0"]) == 2


@pytest.fixture(scope="module")
def grid_sweep(cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    assert main(["sweep", "--out", str(out), "--track", "short", *GRID, "--workers", "2"]) == 0
    return out


@pytest.mark.slow
def test_a_sweep_gives_the_lap_times_of_single_solves(cfg, grid_sweep):
    rows = rows_of(grid_sweep / "results.csv")
    assert len(rows) == 64 and all(r["status"] == "ok" for r in rows)
    track = load_track("short", cfg.track.ds_m)
    base = with_overrides(cfg, {"track.name": "short"})
    for r in rows:                                    # each solved here again, alone
        c = with_overrides(base, {ENERGY: float(r[ENERGY]), RATIO: float(r[RATIO])})
        lap = solve_lap(track, c, SCENARIOS["off"])
        assert float(r["lap_time_s"]) == pytest.approx(lap.solution.lap_time_s, rel=1e-6)
        assert float(r["energy_used_J"]) == pytest.approx(lap.solution.energy_used_J, rel=1e-6)
    # more energy is never slower, at every ratio
    for ratio in {r[RATIO] for r in rows}:
        laps = [float(r["lap_time_s"]) for r in sorted(
            (r for r in rows if r[RATIO] == ratio), key=lambda r: float(r[ENERGY]))]
        assert np.all(np.diff(laps) <= 1e-6)
    front = rows_of(grid_sweep / "pareto.csv")
    assert {f["front"] for f in front} == {"energy", "temperature"}
    fastest = min(rows, key=lambda r: float(r["lap_time_s"]))
    assert any(f["lap_time_s"] == fastest["lap_time_s"] for f in front if f["front"] == "energy")
    for name in ("pareto.png", "heatmap.png", "sweep.json"):
        assert (grid_sweep / name).stat().st_size > 0


def test_a_point_that_fails_is_recorded_and_the_rest_complete(tmp_path):
    # 0.3 MJ cannot drive the short track's lap: infeasible
    assert main(["sweep", "--out", str(tmp_path), "--track", "short", "--workers", "2",
                 "--set", f"{ENERGY}=3e5,3e6,4e6"]) == 0
    rows = {float(r[ENERGY]): r for r in rows_of(tmp_path / "results.csv")}
    assert rows[3e5]["status"] == "InfeasibleError" and "energy budget" in rows[3e5]["reason"]
    assert rows[3e6]["status"] == rows[4e6]["status"] == "ok"


def test_another_sweep_in_the_same_folder_is_refused(grid_sweep, capsys):
    assert main(["sweep", "--out", str(grid_sweep), "--track", "short",
                 "--set", f"{ENERGY}=3e6"]) == 2
    assert "another sweep" in capsys.readouterr().err


def _children(pid):
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True,
                         text=True).stdout
    return [int(x) for x in out.split()]


@pytest.mark.slow
def test_a_killed_sweep_resumes_with_the_missing_points_only(tmp_path):
    """SIGKILL mid-sweep (its workers die with it), then the same command: every point once,
    the finished ones not solved again, a torn last line dropped."""
    cmd = [sys.executable, "-m", "lap_planner", "sweep", "--out", str(tmp_path), "--track",
           "short", "--thermal", "long-run", "--workers", "2",
           "--set", f"{ENERGY}=3e6:5e6:12"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = tmp_path / "results.csv"
    deadline = time.monotonic() + 300
    while not (results.exists() and len(rows_of(results)) >= 3):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.2)
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    for pid in workers:                       # each ends within its parent watch (or solve)
        end = time.monotonic() + 60
        while os.path.exists(f"/proc/{pid}") and time.monotonic() < end:
            time.sleep(0.1)
        assert not os.path.exists(f"/proc/{pid}"), f"worker {pid} outlived its sweep"
    before = rows_of(results)
    assert 3 <= len(before) < 12
    with results.open("a") as f:              # as if killed while writing a row
        f.write("4.5e6,28")
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert f"{len(before)} already in" in again.stderr
    assert f"solving {12 - len(before)} on" in again.stderr
    after = rows_of(results)
    assert len(after) == 12 and len({r[ENERGY] for r in after}) == 12
    assert after[:len(before)] == before and all(r["status"] == "ok" for r in after)


@pytest.mark.slow
def test_a_sweep_on_a_dask_local_cluster_gives_the_same_results(grid_sweep, tmp_path):
    from distributed import LocalCluster
    before = listening()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", worker_dashboard_address=None) as cl:
        opened = listening() - before
        assert opened and all(address in LOOPBACK for address, _ in opened), opened
        assert cl.scheduler_address.startswith("tcp://127.0.0.1:")
        assert main(["sweep", "--out", str(tmp_path), "--track", "short", *GRID,
                     "--scheduler", cl.scheduler_address]) == 0
    local = {(r[ENERGY], r[RATIO]): r for r in rows_of(grid_sweep / "results.csv")}
    dask = rows_of(tmp_path / "results.csv")
    assert len(dask) == 64
    for r in dask:
        assert float(r["lap_time_s"]) == pytest.approx(
            float(local[(r[ENERGY], r[RATIO])]["lap_time_s"]), rel=1e-9)
    assert json.loads((tmp_path / "sweep.json").read_text())["design"]["axes"][0]["key"] == ENERGY


def test_an_unreachable_scheduler_exits_2(tmp_path, capsys):
    import socket
    with socket.socket() as s:                # a free port with nothing behind it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["sweep", "--out", str(tmp_path), "--set", f"{ENERGY}=3e6",
                 "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert "Dask scheduler" in capsys.readouterr().err


@pytest.mark.slow
def test_a_sweep_with_the_nlp_refines_each_point(cfg, tmp_path, capsys):
    args = ["--track", "short", "--thermal", "long-run", "--set", f"{ENERGY}=3e6,4e6"]
    assert main(["sweep", "--out", str(tmp_path / "alg1"), *args]) == 0
    assert main(["sweep", "--out", str(tmp_path / "nlp"), *args, "--nlp"]) == 0
    alg1 = {r[ENERGY]: r for r in rows_of(tmp_path / "alg1" / "results.csv")}
    for r in rows_of(tmp_path / "nlp" / "results.csv"):
        assert r["status"] == "ok" and r["nlp_status"] == "Solve_Succeeded"
        # Problem 1 from Algorithm 1's point: never slower, and close (the relaxation is tight)
        gain = float(alg1[r[ENERGY]]["lap_time_s"]) - float(r["lap_time_s"])
        assert -1e-3 <= gain < 0.01 * float(r["lap_time_s"])
    assert main(["sweep", "--out", str(tmp_path / "off"), "--set", f"{ENERGY}=3e6",
                 "--nlp"]) == 2
    assert "--nlp" in capsys.readouterr().err

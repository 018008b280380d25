"""`lap-planner solve` and `bench`: the file contracts of the README's command-line reference."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli, run_cli_process
from lap_planner.report.files import NODES, PROFILE_COLUMNS, read_profile

SUMMARY_KEYS = {"lap_time_s", "converged", "iterations", "solve_time_s", "transmission",
                "thermal", "energy_budget_J", "energy_used_J", "max_temperature_degC",
                "limiting_node", "track", "history", "config", "sensitivities"}


def test_solve_writes_the_contract_files(tmp_path):
    code, out, err = run_cli_process(["solve", "--out", tmp_path, "--track", "short"])
    assert code == 0, err
    assert "Traceback" not in err and "lap time" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["transmission"] == "fgt" and "gear_ratio" in summary
    assert summary["thermal"] == "off" and summary["converged"] is True
    assert summary["track"]["name"] == "short" and summary["track"]["n_points"] == 300
    assert summary["config"]["vehicle"]["mass_kg"] == 1342.0          # resolved config
    assert len(summary["history"]) == summary["iterations"] == 1
    h = summary["history"][0]
    assert {"lap_time_s", "dv_inf_mps", "solver_status", "solve_time_s"} <= set(h)
    prof = read_profile(tmp_path / "profile.csv")
    assert tuple(prof) == PROFILE_COLUMNS
    ds = prof["s_m"][1] - prof["s_m"][0]
    assert np.sum(ds / prof["v_mps"]) == pytest.approx(summary["lap_time_s"], rel=1e-7)
    assert prof["E_b_J"][0] == summary["energy_budget_J"]
    np.testing.assert_allclose(prof["P_m_W"], prof["F_m_N"] * prof["v_mps"], rtol=1e-6)
    # --thermal off: the network simulated along the unconstrained lap from a cold start
    assert all(np.all(np.isfinite(prof[f"T_{n}_degC"])) for n in NODES)
    assert np.allclose([prof[f"T_{n}_degC"][0] for n in NODES], 60.0)
    assert summary["max_temperature_degC"]["ew"] == pytest.approx(np.max(prof["T_ew_degC"]),
                                                                  abs=2.0)
    png = (tmp_path / "plot.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20000


def test_cvt_scarce_energy_summary(tmp_path, capsys):
    code, _, err = run_cli(["solve", "--out", tmp_path, "--track", "short",
                            "--transmission", "cvt", "--energy-mj", "6"], capsys)
    assert code == 0, err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["transmission"] == "cvt" and "gear_ratio_max" in s and "gear_ratio" not in s
    assert s["energy_budget_J"] == 6e6 and s["energy_used_J"] <= 6e6 * (1 + 1e-7)
    assert s["config"]["transmission"]["type"] == "cvt"
    prof = read_profile(tmp_path / "profile.csv")
    g_max = s["gear_ratio_max"]
    c = s["config"]["transmission"]["cvt"]["coverage"]
    assert np.all(prof["gamma"] <= g_max * (1 + 1e-6))
    assert np.all(prof["gamma"] >= g_max / c * (1 - 1e-6))
    # scarce: the budget binds, so a megajoule is worth lap time (no network: no limit does)
    sens = s["sensitivities"]
    assert sens["source"] == "problem2" and sens["energy_s_per_MJ"] < -0.1
    assert sens["limit_s_per_K"] == dict.fromkeys(NODES, 0.0)


def test_solve_on_a_centreline_csv(tmp_path, capsys):
    from test_track import write_circle_csv
    f = write_circle_csv(tmp_path / "ring.csv", radius=120.0)
    code, _, err = run_cli(["solve", "--out", tmp_path / "o", "--track", f], capsys)
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["track"]["name"] == "ring"
    assert s["track"]["length_m"] == pytest.approx(2 * np.pi * 120.0, rel=1e-3)


def test_not_yet_available_options_exit_2(tmp_path, capsys):
    code, _, err = run_cli(["solve", "--out", tmp_path, "--nlp"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--nlp" in err


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run_cli(["solve", "--out", blocker / "sub"], capsys)
    assert code == 2 and "--out" in err and len(err.strip().splitlines()) == 1


def test_usage_error_is_one_line(capsys):
    code, _, err = run_cli(["solve"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--out" in err


def test_bench_writes_json_and_table(tmp_path):
    code, out, err = run_cli_process(["bench", "--out", tmp_path, "--track", "short",
                                      "--suite", "problem2", "--ds", "20",
                                      "--transmissions", "fgt", "--repeat", "1"])
    assert code == 0, err
    report = json.loads((tmp_path / "problem2.json").read_text())
    (case,) = report["cases"]
    assert case["n_points"] == 150 and case["transmission"] == "fgt"
    parts = case["track_s"] + case["build_s"] + case["solver_s"] + case["other_s"]
    assert parts == pytest.approx(case["wall_s"], rel=1e-9)
    assert case["solver_s"] > 0 and case["peak_rss_MB"] > 50 and case["outer_iterations"] == 0
    assert "wall [s]" in out and "FGT" in out


def test_bench_algorithm1_case(tmp_path):
    code, out, err = run_cli_process(["bench", "--out", tmp_path, "--track", "short",
                                      "--suite", "algorithm1", "--ds", "20",
                                      "--transmissions", "fgt", "--repeat", "1"])
    assert code == 0, err
    cases = json.loads((tmp_path / "algorithm1.json").read_text())["cases"]
    assert [(c["thermal"], c["grid"]) for c in cases] == [
        ("cold-start", "uniform"), ("long-run", "uniform"),
        ("cold-start", "adaptive"), ("long-run", "adaptive")]
    for c in cases:
        assert c["converged"] and c["outer_iterations"] >= 1
        assert len(c["ipm_iterations"]) == c["outer_iterations"] + 1
        assert c["solver_per_iteration_s"] > 0 and c["update_per_iteration_s"] > 0
        assert c["nodes_per_round"][-1] == c["n_points"] <= 150
    assert "| adaptive (" in out


@pytest.mark.slow
def test_bench_plant_speed(tmp_path):
    # a 357 m oval: the 1 ms case of the short track alone takes 80-100 s of a busy machine
    oval = tmp_path / "oval.yaml"
    oval.write_text("name: oval\nlength_m: 357.08\nsegments:\n"
                    "  - {type: straight, length_m: 100}\n"
                    "  - {type: arc, radius_m: 25, angle_deg: 180, direction: right}\n"
                    "  - {type: straight, length_m: 100}\n"
                    "  - {type: arc, radius_m: 25, angle_deg: 180, direction: right}\n")
    code, out, err = run_cli_process(["bench", "--out", tmp_path, "--track", oval,
                                      "--suite", "plant"])
    assert code == 0, err
    cases = json.loads((tmp_path / "plant.json").read_text())["cases"]
    assert [c["dt_s"] for c in cases] == [0.01, 0.001]
    for c in cases:
        assert c["realtime_factor"] == pytest.approx(c["simulated_s"] / c["wall_s"])
        assert c["steps"] == pytest.approx(c["simulated_s"] / c["dt_s"], rel=0.01)


@pytest.mark.slow
def test_bench_frontier_times_the_command(tmp_path):
    """The frontier suite runs ``lap-planner frontier`` as a user would and reads its CSV: on
    the short track 30-50 MJ never binds (its laps take about 9 MJ), so the first budget is
    solved and the nine below it carried."""
    code, out, err = run_cli_process(["bench", "--out", tmp_path, "--track", "short",
                                      "--suite", "frontier", "--ds", "30", "--repeat", "1"])
    assert code == 0, err
    (case,) = json.loads((tmp_path / "frontier.json").read_text())["cases"]
    assert case["points"] == case["solved"] == 10 and case["carried"] == 9
    assert len(case["wall_s"]) == 1 and case["median_wall_s"] == case["wall_s"][0] > 0
    assert len(set(case["lap_time_s"].values())) == 1 and case["peak_rss_MB"] > 50
    assert "| short | 30 | 10 (30:50:10 MJ) | 10 (9) |" in out


def test_benchmark_load_processes_run_and_die_with_their_block():
    from lap_planner.bench import cpu_load
    with cpu_load(2) as load:
        assert len(load.procs) == 2 and all(p.poll() is None for p in load.procs)
    assert all(p.poll() is not None for p in load.procs)


@pytest.mark.slow
def test_reproduce_writes_the_thesis_table_and_its_readme_section(tmp_path, capsys):
    """The thesis' six cases on the short track: every case folder, the table with each of
    its rows, and the README section between its markers replaced (nothing else touched)."""
    readme = tmp_path / "README.md"
    readme.write_text("before\n<!-- reproduction:begin -->\nSTALE TABLE\n"
                      "<!-- reproduction:end -->\nafter\n")
    code, out, err = run_cli(["reproduce", "--out", tmp_path / "r", "--track", "short",
                              "--readme", readme], capsys)
    assert code == 0, err
    table = (tmp_path / "r" / "reproduction.md").read_text()
    for row in ("FGT cold start: limiting node", "Thermal long run: CVT minus FGT lap time",
                "regeneration per lap"):
        assert row in table
    assert all((tmp_path / "r" / case / "summary.json").exists()
               for case in ("fgt_off", "fgt_cold", "fgt_long", "cvt_long"))
    text = readme.read_text()
    assert text.startswith("before\n") and text.endswith("after\n") and "STALE" not in text
    assert "FGT cold start: limiting node" in text

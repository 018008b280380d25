"""Tracks: authored and CSV loaders, their errors, and the v_max(s) envelope."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import SHARED_TRACKS, run_cli
from lap_planner.core.errors import TrackError
from lap_planner.core.params import GRAVITY_MPS2
from lap_planner.core.track import (authored_tracks, cornering_speed, load_track,
                                    max_speed_profile)


def write_circle_csv(path, radius=200.0, n=400, noise=0.0, ccw=True, close=False, seed=0):
    rng = np.random.default_rng(seed)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False) * (1 if ccw else -1)
    x = radius * np.cos(phi) + noise * rng.standard_normal(n)
    y = radius * np.sin(phi) + noise * rng.standard_normal(n)
    rows = [f"{a:.4f},{b:.4f},5.0,5.0" for a, b in zip(x, y)]
    if close:
        rows.append(rows[0])
    path.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + "\n".join(rows) + "\n")
    return path


def test_authored_tracks_have_their_declared_length():
    tracks = authored_tracks()
    assert {"le_mans", "short"} <= set(tracks)
    lm = load_track("le_mans", 10.0)
    assert lm.length_m == pytest.approx(13626, abs=1.0)
    assert lm.n_points == round(lm.length_m / 10.0)
    assert load_track("short", 10.0).length_m == pytest.approx(3000, abs=1.0)


def test_authored_grid_keeps_short_corners(le_mans):
    # the tightest arcs (R = 25 m chicanes) are shorter than some cells: the node must
    # still carry their curvature
    assert np.max(np.abs(le_mans.curvature_1pm)) == pytest.approx(1 / 25.0)
    coarse = load_track("le_mans", 40.0)
    assert np.max(np.abs(coarse.curvature_1pm)) == pytest.approx(1 / 25.0)


@pytest.mark.parametrize("close", [False, True])
def test_csv_circle_length_and_curvature(tmp_path, close):
    f = write_circle_csv(tmp_path / "circle.csv", radius=200.0, close=close)
    tr = load_track(str(f), ds_m=5.0, smoothing_m=10.0)
    assert tr.length_m == pytest.approx(2 * math.pi * 200.0, rel=1e-4)
    assert np.allclose(tr.cell_m, 5.0, rtol=0.01) and tr.uniform
    np.testing.assert_allclose(tr.curvature_1pm, 1 / 200.0, rtol=2e-3)


def test_csv_clockwise_is_negative_and_smoothing_reduces_noise(tmp_path):
    f = write_circle_csv(tmp_path / "noisy.csv", radius=300.0, n=600, noise=0.3, ccw=False)
    rough = load_track(str(f), 5.0, smoothing_m=0.0)
    smooth = load_track(str(f), 5.0, smoothing_m=30.0)
    # the cell-wise maximum of |kappa| biases the mean up a little on a noisy line
    assert np.mean(smooth.curvature_1pm) == pytest.approx(-1 / 300.0, rel=0.05)
    assert np.std(smooth.curvature_1pm) < 0.2 * np.std(rough.curvature_1pm)


def test_csv_elevation_gives_grade(tmp_path):
    n, radius = 400, 400.0
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    z = 10.0 * np.sin(phi)                          # +-10 m over the lap
    rows = [f"{radius*math.cos(p):.3f},{radius*math.sin(p):.3f},{h:.3f}"
            for p, h in zip(phi, z)]
    f = tmp_path / "hill.csv"
    f.write_text("# x_m,y_m,elev_m\n" + "\n".join(rows) + "\n")
    tr = load_track(str(f), 10.0, smoothing_m=5.0)
    # dz/ds = 10 cos(phi) / R at phi = 0 (s = 0)
    assert tr.grade_rad[0] == pytest.approx(10.0 / radius, rel=0.05)
    assert np.sum(np.tan(tr.grade_rad) * tr.cell_m) == pytest.approx(0.0, abs=0.01)  # closes


@pytest.mark.parametrize("body,expect", [
    ("1,2,5,5\n3,4,5,5\n5,7,5,5\n", "3 distinct points; allowed: at least 4"),
    ("0,0,5,5\n10,0,5,5\n10,0,5,5\n10,10,5,5\n0,10,5,5\n", "line 4: duplicate point"),
    ("0,0,5,5\n10,0,5,5\n10,abc,5,5\n0,10,5,5\n", "line 4: column y_m = 'abc' is not a number"),
    ("0,0,5,5\n10,0,5,5\n10,nan,5,5\n0,10,5,5\n", "line 4: column y_m = 'nan'"),
])
def test_csv_errors_name_the_line(tmp_path, capsys, body, expect):
    f = tmp_path / "bad.csv"
    f.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n" + body)
    with pytest.raises(TrackError, match=expect.replace("(", r"\(")):
        load_track(str(f), 10.0)
    code, _, err = run_cli(["solve", "--out", tmp_path / "o", "--track", f], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and str(f) in err


def test_unreachable_track_path(tmp_path, capsys):
    code, _, err = run_cli(["solve", "--out", tmp_path, "--track", tmp_path / "no.csv"],
                           capsys)
    assert code == 2 and "no such track file" in err and "le_mans" in err


def test_authored_segment_errors(tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("name: t\nsegments:\n  - {type: straight, length_m: 100}\n"
                 "  - {type: arc, radius_m: -5, angle_deg: 180, direction: left}\n")
    with pytest.raises(TrackError, match=r"segments\[1\]: radius_m = -5"):
        load_track(str(f), 10.0)
    f.write_text("name: t\nlength_m: 500\nsegments:\n  - {type: straight, length_m: 100}\n"
                 "  - {type: straight, length_m: 100}\n")
    with pytest.raises(TrackError, match="add up to 200 m but length_m = 500"):
        load_track(str(f), 10.0)


def test_cornering_speed_formula(cfg):
    veh = cfg.vehicle
    m, mu, rho, cla = cfg.mass_kg, veh.tyre_friction, veh.air_density_kgpm3, \
        veh.downforce_area_m2
    radius = 50.0
    v = cornering_speed(np.array([1 / radius]), veh, m)[0]
    # lateral force balance: m v^2 / R = mu (m g + 0.5 rho ClA v^2)
    assert m * v ** 2 / radius == pytest.approx(mu * (m * GRAVITY_MPS2 + 0.5 * rho * cla * v ** 2))
    # enough downforce: no cornering limit at all
    assert np.isinf(cornering_speed(np.array([1e-4]), veh, m)[0])


def test_vmax_envelope_is_drivable(cfg, le_mans):
    v = max_speed_profile(le_mans, cfg.vehicle, cfg.mass_kg)
    vc = np.minimum(cornering_speed(le_mans.curvature_1pm, cfg.vehicle, cfg.mass_kg),
                    cfg.vehicle.top_speed_mps)
    assert np.all(v <= vc + 1e-9)
    # braking from each node to the next never needs more than max_deceleration (closed lap)
    decel = (v ** 2 - np.roll(v, -1) ** 2) / (2 * le_mans.cell_m)
    assert np.max(decel) <= cfg.vehicle.max_deceleration_mps2 * (1 + 1e-9)
    assert np.min(v) == pytest.approx(np.min(vc))


def test_vmax_of_a_stretch_brakes_for_nothing_past_its_end(cfg, le_mans):
    """A stretch that is not a lap (an open horizon) ends at its own cornering limit: the
    closed lap's envelope brakes its end for the corner at its start."""
    closed = max_speed_profile(le_mans, cfg.vehicle, cfg.mass_kg)
    vc = np.minimum(cornering_speed(le_mans.curvature_1pm, cfg.vehicle, cfg.mass_kg),
                    cfg.vehicle.top_speed_mps)
    stretch = max_speed_profile(le_mans, cfg.vehicle, cfg.mass_kg, closed=False)
    assert stretch[-1] == pytest.approx(vc[-1]) and np.all(stretch >= closed - 1e-9)
    decel = (stretch[:-1] ** 2 - stretch[1:] ** 2) / (2 * le_mans.cell_m[:-1])
    assert np.max(decel) <= cfg.vehicle.max_deceleration_mps2 * (1 + 1e-9)
    assert np.all(stretch <= vc + 1e-9)


@pytest.mark.parametrize("name,length", [("Monza.csv", 5790), ("Spa.csv", 7000),
                                         ("berlin_2018_GRTO.csv", 2327),
                                         ("LeMans_zaggyai_centerline_xy_enu.csv", 13570)])
def test_shared_real_tracks_load(name, length):
    path = SHARED_TRACKS / name
    if not path.exists():
        pytest.skip(f"{path} not present (optional reference data)")
    tr = load_track(str(path), 10.0)
    assert tr.length_m == pytest.approx(length, rel=0.02)
    assert np.all(np.isfinite(tr.curvature_1pm)) and np.all(np.isfinite(tr.grade_rad))

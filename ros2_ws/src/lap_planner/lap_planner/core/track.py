"""Tracks: the space grid, curvature, grade and the maximum-speed profile v_max(s).

The thesis condenses track, vehicle dynamics and driver into v_max(s) (section II-B, eq. (7)).
We derive it from the centreline curvature kappa(s):

- cornering: m v^2 |kappa| <= mu (m g + 0.5 rho C_L A v^2), i.e.
  v^2 <= mu m g / (m |kappa| - 0.5 mu rho C_L A)   (unbounded when the denominator is <= 0);
- a top-speed cap;
- a braking envelope: v_i^2 <= v_{i+1}^2 + 2 a_brake ds, swept backwards around the closed lap,
  so that a driver can actually follow v_max with the car's deceleration.

Two sources of geometry:

- authored tracks: a YAML list of straights and arcs (``tracks/*.yaml``);
- racetrack-database centrelines (``# x_m,y_m,w_tr_right_m,w_tr_left_m``, optionally
  ``elev_m``): closed with a periodic cubic spline, curvature smoothed with a periodic Gaussian.

Both are first sampled on a fine 1 m grid; each node of the planning grid takes the largest
|kappa| within its cell, so that no corner shorter than ds is lost.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d, maximum_filter1d, uniform_filter1d

from lap_planner.core.errors import TrackError
from lap_planner.core.params import GRAVITY_MPS2, VehicleParams

FINE_STEP_M = 1.0


@dataclass(frozen=True)
class Track:
    """A closed track on a uniform grid of N nodes; node N would coincide with node 0.

    Arrays have shape (N,): ``s_m`` [m], ``curvature_1pm`` [1/m, signed, left positive],
    ``grade_rad`` [rad, positive uphill]. ``xy_m`` (M, 2) is the centreline for plots.
    """

    name: str
    length_m: float
    s_m: np.ndarray
    curvature_1pm: np.ndarray
    grade_rad: np.ndarray
    xy_m: np.ndarray

    @property
    def n_points(self) -> int:
        return int(self.s_m.size)

    @property
    def ds_m(self) -> float:
        return self.length_m / self.n_points

    def at(self, values: np.ndarray, s_m):
        """``values`` on the grid (N,) at lap position(s) ``s_m`` [m] (any, taken modulo the
        lap), linearly interpolated; after node N-1 the lap returns to node 0."""
        return periodic_interp(self.s_m, self.length_m, values, s_m)


def periodic_interp(grid_m: np.ndarray, period_m: float, values: np.ndarray, x_m):
    """Linear interpolation on an increasing grid in [0, period) of a periodic quantity."""
    return np.interp(np.mod(x_m, period_m), np.append(grid_m, period_m),
                     np.append(values, values[0]))


def _to_grid(name: str, s_fine: np.ndarray, kappa_fine: np.ndarray, grade_fine: np.ndarray,
             length_m: float, ds_m: float, xy: np.ndarray) -> Track:
    n = max(4, int(round(length_m / ds_m)))
    step = length_m / n
    s = np.arange(n) * step
    # node i owns the cell [s_i - step/2, s_i + step/2): take the largest |kappa| in it
    width = max(1, int(round(step / (s_fine[1] - s_fine[0]))))
    kabs = maximum_filter1d(np.abs(kappa_fine), size=width, mode="wrap")
    idx = np.searchsorted(s_fine, s) % s_fine.size
    sign = np.sign(uniform_filter1d(kappa_fine, size=width, mode="wrap")[idx])
    grade = uniform_filter1d(grade_fine, size=width, mode="wrap")[idx]
    return Track(name=name, length_m=float(length_m), s_m=s, curvature_1pm=sign * kabs[idx],
                 grade_rad=grade, xy_m=xy)


# --------------------------------------------------------------------------------------------
# Authored tracks: straights and arcs
# --------------------------------------------------------------------------------------------

def _segment_fields(seg, where):
    if not isinstance(seg, dict) or seg.get("type") not in ("straight", "arc"):
        raise TrackError(f"{where}: each segment needs type: straight or arc, got {seg!r}")
    allowed = {"straight": {"type", "length_m", "grade_pct", "name"},
               "arc": {"type", "length_m", "radius_m", "angle_deg", "direction", "grade_pct",
                       "name"}}[seg["type"]]
    unknown = set(seg) - allowed
    if unknown:
        raise TrackError(f"{where}: unknown key {sorted(unknown)[0]}; allowed: "
                         + ", ".join(sorted(allowed)))

    def num(key, positive=True):
        val = seg.get(key)
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) \
                or (positive and val <= 0):
            raise TrackError(f"{where}: {key} = {val!r}; allowed: a "
                             f"{'positive ' if positive else ''}finite number")
        return float(val)

    grade = num("grade_pct", positive=False) / 100.0 if "grade_pct" in seg else 0.0
    if seg["type"] == "straight":
        return num("length_m"), 0.0, grade
    radius = num("radius_m")
    if ("length_m" in seg) == ("angle_deg" in seg):
        raise TrackError(f"{where}: an arc needs exactly one of length_m or angle_deg")
    length = num("length_m") if "length_m" in seg else radius * math.radians(num("angle_deg"))
    direction = seg.get("direction")
    if direction not in ("left", "right"):
        raise TrackError(f"{where}: direction = {direction!r}; allowed: left or right")
    return length, (1.0 if direction == "left" else -1.0) / radius, grade


def load_authored(path: Path, ds_m: float) -> Track:
    """Load an authored segment track (YAML with ``name``, ``length_m``, ``segments``)."""
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise TrackError(f"{path}: cannot read track file ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise TrackError(f"{path}: is not valid YAML ({exc})".replace("\n", " ")) from None
    if not isinstance(data, dict) or not isinstance(data.get("segments"), list):
        raise TrackError(f"{path}: an authored track needs a 'segments' list")
    segs = [_segment_fields(seg, f"{path}: segments[{i}]") for i, seg in enumerate(data["segments"])]
    if len(segs) < 2:
        raise TrackError(f"{path}: segments has {len(segs)} entries; allowed: at least 2")
    lengths = np.array([s[0] for s in segs])
    total = float(lengths.sum())
    declared = data.get("length_m")
    if declared is not None and abs(total - float(declared)) > 0.005 * float(declared):
        raise TrackError(f"{path}: segments add up to {total:.0f} m but length_m = {declared}; "
                         "allowed: within 0.5 %")
    ends = np.cumsum(lengths)
    n_fine = int(math.ceil(total / FINE_STEP_M))
    s_fine = (np.arange(n_fine) + 0.5) * (total / n_fine)
    which = np.minimum(np.searchsorted(ends, s_fine, side="right"), len(segs) - 1)
    kappa = np.array([s[1] for s in segs])[which]
    grade = np.arctan(np.array([s[2] for s in segs])[which])
    heading = np.cumsum(kappa) * (total / n_fine)
    xy = np.cumsum(np.column_stack([np.cos(heading), np.sin(heading)]), axis=0) * (total / n_fine)
    return _to_grid(str(data.get("name", path.stem)), s_fine, kappa, grade, total, ds_m, xy)


# --------------------------------------------------------------------------------------------
# Racetrack-database centrelines
# --------------------------------------------------------------------------------------------

def _read_centreline(path: Path):
    try:
        handle = path.open(newline="")
    except OSError as exc:
        raise TrackError(f"{path}: cannot read track file ({exc.strerror})") from None
    columns = None
    rows, lines = [], []
    with handle:
        for lineno, row in enumerate(csv.reader(handle), start=1):
            if not row or not "".join(row).strip():
                continue
            if row[0].lstrip().startswith("#"):
                if columns is None:
                    columns = [c.strip().lstrip("#").strip() for c in row]
                continue
            if columns is None:
                columns = ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"][:len(row)]
            values = []
            for col, cell in zip(columns, row):
                try:
                    val = float(cell)
                except ValueError:
                    raise TrackError(f"{path}: line {lineno}: column {col} = {cell.strip()!r} "
                                     "is not a number") from None
                if not math.isfinite(val):
                    raise TrackError(f"{path}: line {lineno}: column {col} = {cell.strip()!r}; "
                                     "allowed: a finite number")
                values.append(val)
            if len(values) < 2:
                raise TrackError(f"{path}: line {lineno}: needs at least x_m and y_m")
            rows.append(values)
            lines.append(lineno)
    if columns is None or "x_m" not in columns or "y_m" not in columns:
        raise TrackError(f"{path}: header must name columns x_m and y_m "
                         "(racetrack-database format '# x_m,y_m,w_tr_right_m,w_tr_left_m')")
    width = min(len(r) for r in rows) if rows else 0
    data = np.array([r[:width] for r in rows]) if rows else np.zeros((0, 2))
    return columns[:width], data, lines


def load_centreline(path: Path, ds_m: float, smoothing_m: float) -> Track:
    """Load a racetrack-database style centreline CSV as a closed track."""
    columns, data, lines = _read_centreline(path)
    ix, iy = columns.index("x_m"), columns.index("y_m")
    xy = data[:, [ix, iy]]
    elev = data[:, columns.index("elev_m")] if "elev_m" in columns else np.zeros(len(xy))
    if len(xy) >= 2 and np.allclose(xy[0], xy[-1]):
        xy, elev, lines = xy[:-1], elev[:-1], lines[:-1]       # explicitly closed polyline
    if len(xy) < 4:
        raise TrackError(f"{path}: has {len(xy)} distinct points; allowed: at least 4")
    seg = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
    if np.any(seg < 1e-6):
        k = int(np.argmax(seg < 1e-6))
        other = lines[(k + 1) % len(lines)]
        raise TrackError(f"{path}: line {other}: duplicate point (same x_m, y_m as line "
                         f"{lines[k]}); allowed: distinct consecutive points")
    knots = np.concatenate([[0.0], np.cumsum(seg)])
    closed = np.vstack([xy, xy[:1]])
    spline = CubicSpline(knots, closed, bc_type="periodic")
    elev_spline = CubicSpline(knots, np.append(elev, elev[0]), bc_type="periodic")
    # arc length of the spline, then resample it uniformly on the fine grid
    u = np.linspace(0.0, knots[-1], int(math.ceil(knots[-1] / (FINE_STEP_M / 4))) + 1)
    du = np.linalg.norm(spline(u, 1), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (du[1:] + du[:-1]) * np.diff(u))])
    length = float(arc[-1])
    n_fine = int(math.ceil(length / FINE_STEP_M))
    s_fine = np.arange(n_fine) * (length / n_fine)
    uf = np.interp(s_fine, arc, u)
    d1, d2 = spline(uf, 1), spline(uf, 2)
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(
        np.linalg.norm(d1, axis=1) ** 3, 1e-12)
    slope = elev_spline(uf, 1) / np.maximum(np.linalg.norm(d1, axis=1), 1e-12)
    if smoothing_m > 0:
        sigma = smoothing_m / (length / n_fine)
        kappa = gaussian_filter1d(kappa, sigma, mode="wrap")
        slope = gaussian_filter1d(slope, 4 * sigma, mode="wrap")
    return _to_grid(path.stem, s_fine, kappa, np.arctan(slope), length, ds_m, spline(uf))


# --------------------------------------------------------------------------------------------
# Entry point and the speed profile
# --------------------------------------------------------------------------------------------

def authored_tracks() -> dict[str, Path]:
    """Names of the authored tracks shipped with the package."""
    from lap_planner.resources import resource_dir
    return {p.stem: p for p in sorted(resource_dir("tracks").glob("*.yaml"))}


def load_track(name_or_path: str, ds_m: float, smoothing_m: float = 15.0) -> Track:
    """Load an authored track by name, or a file (``.yaml`` authored, otherwise CSV)."""
    known = authored_tracks()
    if name_or_path in known:
        return load_authored(known[name_or_path], ds_m)
    path = Path(name_or_path)
    if not path.exists():
        raise TrackError(f"{name_or_path}: no such track file; allowed: a file path or one of "
                         + ", ".join(known))
    if path.suffix.lower() in (".yaml", ".yml"):
        return load_authored(path, ds_m)
    return load_centreline(path, ds_m, smoothing_m)


def cornering_speed(curvature_1pm: np.ndarray, vehicle: VehicleParams, mass_kg: float
                    ) -> np.ndarray:
    """Steady-state cornering limit [m/s], shape of ``curvature_1pm``; inf where unbounded."""
    aero = 0.5 * vehicle.tyre_friction * vehicle.air_density_kgpm3 * vehicle.downforce_area_m2
    denom = mass_kg * np.abs(curvature_1pm) - aero
    with np.errstate(divide="ignore", invalid="ignore"):
        v2 = np.where(denom > 0, vehicle.tyre_friction * mass_kg * GRAVITY_MPS2 / denom, np.inf)
    return np.sqrt(v2)


def max_speed_profile(track: Track, vehicle: VehicleParams, mass_kg: float) -> np.ndarray:
    """v_max(s) [m/s], shape (N,): cornering limit, top-speed cap and braking envelope."""
    v2 = np.minimum(cornering_speed(track.curvature_1pm, vehicle, mass_kg),
                    vehicle.top_speed_mps) ** 2
    brake = 2.0 * vehicle.max_deceleration_mps2 * track.ds_m
    n = v2.size
    start = int(np.argmin(v2))              # the slowest point is never raised by braking
    for k in range(1, n + 1):               # one backward sweep from it around the loop
        i = (start - k) % n
        v2[i] = min(v2[i], v2[(i + 1) % n] + brake)
    return np.sqrt(v2)

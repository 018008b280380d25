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

Both are first sampled on a fine 1 m grid, kept with the track (``Geometry``). A planning grid,
uniform (``load_track``) or not (``Track.on_grid``), is sampled from it by one rule: node i
stands for the stretch from the midpoint of the cell before it to the midpoint of its own and
takes the largest |kappa| within it (so that no corner shorter than a cell is lost) and its
mean grade.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from lap_planner.core.errors import TrackError
from lap_planner.core.inputs import MAX_TRACK_BYTES, load_yaml_file, read_text, show
from lap_planner.core.params import GRAVITY_MPS2, VehicleParams

FINE_STEP_M = 1.0
# What a track may be (a bad file is a clear TrackError, never gigabytes of arrays):
MIN_LAP_M = 10.0                 # shorter is no circuit (and no meaningful grid)
MAX_LAP_M = 100_000.0            # the longest circuits raced are about 25 km
MAX_NODES = 20_000               # planning-grid nodes (ds = 0.7 m on Le Mans)
MAX_SEGMENTS = 10_000            # authored straights and arcs
MAX_POINTS = 200_000             # centreline rows
MAX_COORDINATE_M = 1e6           # |x|, |y| of a centreline (a local frame, not a projection)
MAX_ELEVATION_M = 1e4
MAX_GRADE = 0.35                 # 35 %: steeper than any circuit (Eau Rouge is about 17 %)
MAX_SMOOTHING_M = 500.0
MAX_CLOSING_GAP_M = 50.0         # a centreline's last point to its first: beyond, it is open
CENTRELINE_COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m", "elev_m")


@dataclass(frozen=True)
class Geometry:
    """The lap on the fine grid (``FINE_STEP_M``), arrays of shape (M,): ``s_m`` [m],
    ``curvature_1pm`` [1/m], ``grade_rad`` [rad]: what every planning grid is sampled from."""

    s_m: np.ndarray
    curvature_1pm: np.ndarray
    grade_rad: np.ndarray


@dataclass(frozen=True)
class Track:
    """A closed track on a grid of N increasing nodes from s = 0; node N would coincide with
    node 0, and cell i runs from node i to node i+1 (``cell_m``, uniform or not).

    Arrays have shape (N,): ``s_m`` [m], ``curvature_1pm`` [1/m, signed, left positive],
    ``grade_rad`` [rad, positive uphill]. ``xy_m`` (M, 2) is the centreline for plots.
    ``v_max_mps(vehicle, mass)`` is the car's speed limit along the track, computed once per
    car and kept with the track. ``geometry`` is the fine lap it was sampled from.
    ``speed_cap_mps`` (N,), if given, caps v_max node by node (a neutralisation, ``capped``).
    """

    name: str
    length_m: float
    s_m: np.ndarray
    curvature_1pm: np.ndarray
    grade_rad: np.ndarray
    xy_m: np.ndarray
    geometry: Geometry | None = field(default=None, compare=False, repr=False)
    speed_cap_mps: np.ndarray | None = field(default=None, compare=False, repr=False)
    _v_max: dict = field(default_factory=dict, init=False, compare=False, repr=False)

    def v_max_mps(self, vehicle: VehicleParams, mass_kg: float) -> np.ndarray:
        """v_max(s) [m/s], (N,), of a car on this track (``max_speed_profile``), read-only."""
        key = (vehicle, float(mass_kg))
        if key not in self._v_max:
            v = max_speed_profile(self, vehicle, mass_kg, cap_mps=self.speed_cap_mps)
            v.setflags(write=False)
            self._v_max[key] = v
        return self._v_max[key]

    @property
    def n_points(self) -> int:
        return int(self.s_m.size)

    @property
    def cell_m(self) -> np.ndarray:
        """Length of each cell [m], (N,): node i to node i+1 (the last one to the line)."""
        return np.diff(np.append(self.s_m, self.length_m))

    @property
    def uniform(self) -> bool:
        cell = self.cell_m
        return bool(np.ptp(cell) <= 1e-9 * cell.max())

    def spacing_text(self) -> str:
        """The grid spacing for people: "10.00 m" or "2.00-40.00 m (non-uniform)"."""
        cell = self.cell_m
        if self.uniform:
            return f"{cell[0]:.2f} m"
        return f"{cell.min():.2f}-{cell.max():.2f} m (non-uniform)"

    def on_grid(self, s_nodes_m: np.ndarray) -> Track:
        """The same lap sampled on the nodes ``s_nodes_m`` [m]: increasing from 0, within the
        lap, at least 4 of them."""
        s = np.asarray(s_nodes_m, dtype=float)
        if self.geometry is None:
            raise ValueError(f"track {self.name} has no fine geometry to sample again")
        if s.ndim != 1 or s.size < 4 or s[0] != 0.0 or np.any(np.diff(s) <= 0) \
                or s[-1] >= self.length_m or s.size > MAX_NODES:
            raise ValueError(f"grid nodes must increase from 0 m within the {self.length_m:.0f}"
                             f" m lap, 4 to {MAX_NODES} of them")
        return _sample(self.name, self.geometry, self.length_m, s, self.xy_m)

    def repeated(self, laps: int) -> Track:
        """``laps`` laps of this track end to end on one grid (a stint): node k N + i is node
        i of lap k + 1, and the last lap closes onto the first. The centreline is the lap's;
        no fine geometry (a stint is not sampled again)."""
        if not 1 <= laps <= MAX_NODES // self.n_points:
            raise ValueError(f"{laps} laps of {self.n_points} nodes; allowed: 1 to "
                             f"{MAX_NODES // self.n_points} ({MAX_NODES} nodes in all)")
        return Track(name=self.name if laps == 1 else f"{self.name} x{laps}",
                     length_m=self.length_m * laps,
                     s_m=np.concatenate([self.s_m + k * self.length_m for k in range(laps)]),
                     curvature_1pm=np.tile(self.curvature_1pm, laps),
                     grade_rad=np.tile(self.grade_rad, laps), xy_m=self.xy_m)

    def capped(self, cap_mps) -> Track:
        """This track with v_max capped at ``cap_mps`` (N,) [m/s] (inf: no cap), the braking
        envelope into the cap included (a neutralisation: a safety car, a slow zone)."""
        cap = np.broadcast_to(np.asarray(cap_mps, dtype=float), (self.n_points,)).copy()
        if np.any(np.isnan(cap)) or np.any(cap <= 0):
            raise ValueError("a speed cap must be positive (inf: none)")
        return dataclasses.replace(self, speed_cap_mps=cap)

    def at(self, values: np.ndarray, s_m):
        """``values`` on the grid (N,) at lap position(s) ``s_m`` [m] (any, taken modulo the
        lap), linearly interpolated; after node N-1 the lap returns to node 0."""
        return periodic_interp(self.s_m, self.length_m, values, s_m)


def periodic_interp(grid_m: np.ndarray, period_m: float, values: np.ndarray, x_m):
    """Linear interpolation on an increasing grid in [0, period) of a periodic quantity."""
    return np.interp(np.mod(x_m, period_m), np.append(grid_m, period_m),
                     np.append(values, values[0]))


def _check_length(source, length_m: float, ds_m: float) -> int:
    """The number of planning nodes of a lap of ``length_m`` at ``ds_m``, within the limits."""
    if not MIN_LAP_M <= length_m <= MAX_LAP_M:
        raise TrackError(f"{source}: lap length {length_m:.4g} m; allowed: {MIN_LAP_M:g} to "
                         f"{MAX_LAP_M:g} m")
    if not (math.isfinite(ds_m) and ds_m > 0):
        raise TrackError(f"{source}: grid step ds_m = {ds_m!r}; allowed: a number > 0 m")
    n = max(4, int(round(length_m / ds_m)))
    if n > MAX_NODES:
        raise TrackError(f"{source}: ds_m = {ds_m:g} m gives {n} nodes on this "
                         f"{length_m:.0f} m lap; allowed: at most {MAX_NODES} nodes "
                         f"(ds_m >= {length_m / MAX_NODES:.3g} m)")
    return n


def _to_grid(name: str, s_fine: np.ndarray, kappa_fine: np.ndarray, grade_fine: np.ndarray,
             length_m: float, ds_m: float, xy: np.ndarray) -> Track:
    n = _check_length(name, length_m, ds_m)
    geometry = Geometry(s_m=s_fine, curvature_1pm=kappa_fine, grade_rad=grade_fine)
    return _sample(name, geometry, float(length_m), np.arange(n) * (length_m / n), xy)


def _sample(name: str, geo: Geometry, length_m: float, s: np.ndarray, xy: np.ndarray) -> Track:
    """Node i owns [s_i - c_(i-1)/2, s_i + c_i/2) (c the cells, around the lap): the largest
    |kappa| in it, signed as its mean curvature (left if that is 0: a chicane), and its mean
    grade. A window without a fine point of its own (a cell under the fine step) takes the
    point at its start: reduceat gives exactly that where the next index is not larger."""
    m = geo.s_m.size
    cells = np.diff(np.append(s, length_m))
    start = np.searchsorted(geo.s_m, np.mod(s - 0.5 * np.roll(cells, 1), length_m)) % m
    first = start[0]                   # roll the fine lap so that node 0's window starts it
    idx = (start - first) % m
    idx[0] = 0
    kappa, grade = np.roll(geo.curvature_1pm, -first), np.roll(geo.grade_rad, -first)
    count = np.maximum(np.diff(np.append(idx, m)), 1)
    sign = np.where(np.add.reduceat(kappa, idx) < 0, -1.0, 1.0)
    return Track(name=name, length_m=length_m, s_m=s,
                 curvature_1pm=sign * np.maximum.reduceat(np.abs(kappa), idx),
                 grade_rad=np.add.reduceat(grade, idx) / count, xy_m=xy, geometry=geo)


# --------------------------------------------------------------------------------------------
# Authored tracks: straights and arcs
# --------------------------------------------------------------------------------------------

def _segment_fields(seg, where):
    if not isinstance(seg, dict) or seg.get("type") not in ("straight", "arc"):
        raise TrackError(f"{where}: each segment needs type: straight or arc, got {show(seg)}")
    allowed = {"straight": {"type", "length_m", "grade_pct", "name"},
               "arc": {"type", "length_m", "radius_m", "angle_deg", "direction", "grade_pct",
                       "name"}}[seg["type"]]
    unknown = set(seg) - allowed
    if unknown:
        raise TrackError(f"{where}: unknown key {sorted(unknown)[0]}; allowed: "
                         + ", ".join(sorted(allowed)))

    def num(key, positive=True, limit=MAX_LAP_M, unit="m"):
        val = seg.get(key)
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) \
                or (positive and val <= 0) or abs(val) > limit:
            raise TrackError(f"{where}: {key} = {show(val)}; allowed: a "
                             f"{'positive ' if positive else ''}number of at most {limit:g} {unit}")
        return float(val)

    grade = (num("grade_pct", positive=False, limit=100 * MAX_GRADE, unit="%") / 100.0
             if "grade_pct" in seg else 0.0)
    if seg["type"] == "straight":
        return num("length_m"), 0.0, grade
    radius = num("radius_m")
    if ("length_m" in seg) == ("angle_deg" in seg):
        raise TrackError(f"{where}: an arc needs exactly one of length_m or angle_deg")
    length = (num("length_m") if "length_m" in seg
              else radius * math.radians(num("angle_deg", limit=360.0, unit="deg")))
    direction = seg.get("direction")
    if direction not in ("left", "right"):
        raise TrackError(f"{where}: direction = {show(direction)}; allowed: left or right")
    return length, (1.0 if direction == "left" else -1.0) / radius, grade


def load_authored(path: Path, ds_m: float) -> Track:
    """Load an authored segment track (YAML with ``name``, ``length_m``, ``segments``)."""
    data = load_yaml_file(path, MAX_TRACK_BYTES, "track file", TrackError)
    if not isinstance(data, dict) or not isinstance(data.get("segments"), list):
        raise TrackError(f"{path}: an authored track needs a 'segments' list")
    unknown = set(data) - {"name", "length_m", "segments"}
    if unknown:
        raise TrackError(f"{path}: unknown key {str(sorted(map(str, unknown))[0])[:60]}; "
                         "allowed: name, length_m, segments")
    if not 2 <= len(data["segments"]) <= MAX_SEGMENTS:
        raise TrackError(f"{path}: segments has {len(data['segments'])} entries; allowed: 2 to "
                         f"{MAX_SEGMENTS}")
    segs = [_segment_fields(seg, f"{path}: segments[{i}]")
            for i, seg in enumerate(data["segments"])]
    lengths = np.array([s[0] for s in segs])
    total = float(lengths.sum())
    declared = data.get("length_m")
    if declared is not None:
        if isinstance(declared, bool) or not isinstance(declared, (int, float)) \
                or not 0 < declared < math.inf:
            raise TrackError(f"{path}: length_m = {show(declared)}; allowed: a positive number "
                             "[m] (or leave it out)")
        if abs(total - float(declared)) > 0.005 * float(declared):
            raise TrackError(f"{path}: segments add up to {total:.0f} m but length_m = "
                             f"{declared:g}; allowed: within 0.5 %")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name.strip() or len(name) > 100:
        raise TrackError(f"{path}: name = {show(name)}; allowed: a text of 1 to 100 characters")
    _check_length(path, total, ds_m)
    ends = np.cumsum(lengths)
    n_fine = int(math.ceil(total / FINE_STEP_M))
    s_fine = (np.arange(n_fine) + 0.5) * (total / n_fine)
    which = np.minimum(np.searchsorted(ends, s_fine, side="right"), len(segs) - 1)
    kappa = np.array([s[1] for s in segs])[which]
    grade = np.arctan(np.array([s[2] for s in segs])[which])
    heading = np.cumsum(kappa) * (total / n_fine)
    xy = np.cumsum(np.column_stack([np.cos(heading), np.sin(heading)]), axis=0) * (total / n_fine)
    return _to_grid(name, s_fine, kappa, grade, total, ds_m, xy)


# --------------------------------------------------------------------------------------------
# Racetrack-database centrelines
# --------------------------------------------------------------------------------------------

def _read_centreline(path: Path):
    text = read_text(path, MAX_TRACK_BYTES, "track file", TrackError)
    try:
        return _parse_centreline(path, csv.reader(text.splitlines()))
    except csv.Error as exc:
        raise TrackError(f"{path}: not a CSV centreline ({exc}); allowed: comma-separated "
                         "numbers, one point a line") from None


def _parse_centreline(path: Path, reader):
    columns = used = None
    rows, lines = [], []
    for lineno, row in enumerate(reader, start=1):
        if not row or not "".join(row).strip():
            continue
        if row[0].lstrip().startswith("#"):
            if columns is None:
                columns = [c.strip().lstrip("#").strip() for c in row]
            continue
        if columns is None:
            columns = ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"][:len(row)]
        if used is None:                 # the columns we read (others, e.g. notes, are not)
            used = [k for k, c in enumerate(columns) if c in CENTRELINE_COLUMNS]
        if used and len(row) <= used[-1]:
            raise TrackError(f"{path}: line {lineno}: {len(row)} values; allowed: one for each "
                             f"of the columns {', '.join(columns[k] for k in used)}")
        if len(rows) >= MAX_POINTS:
            raise TrackError(f"{path}: more than {MAX_POINTS} points; allowed: at most "
                             f"{MAX_POINTS}")
        values = []
        for k in used:
            col, cell = columns[k], row[k]
            try:
                val = float(cell) if len(cell) <= 40 else math.nan
            except ValueError:
                raise TrackError(f"{path}: line {lineno}: column {col} = "
                                 f"{show(cell.strip())} is not a number") from None
            limit = MAX_ELEVATION_M if col == "elev_m" else MAX_COORDINATE_M
            if not (math.isfinite(val) and abs(val) <= limit):
                raise TrackError(f"{path}: line {lineno}: column {col} = "
                                 f"{show(cell.strip())}; allowed: a number of at most "
                                 f"{limit:g} m in magnitude")
            values.append(val)
        rows.append(values)
        lines.append(lineno)
    if columns is None or "x_m" not in columns or "y_m" not in columns:
        raise TrackError(f"{path}: header must name columns x_m and y_m "
                         "(racetrack-database format '# x_m,y_m,w_tr_right_m,w_tr_left_m')")
    names = [c for c in columns if c in CENTRELINE_COLUMNS]
    return names, np.array(rows, dtype=float).reshape(len(rows), len(names)), lines


def load_centreline(path: Path, ds_m: float, smoothing_m: float) -> Track:
    """Load a racetrack-database style centreline CSV as a closed track."""
    if not 0 <= smoothing_m <= MAX_SMOOTHING_M:
        raise TrackError(f"{path}: curvature smoothing {smoothing_m:g} m; allowed: 0 to "
                         f"{MAX_SMOOTHING_M:g} m")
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
    seen: dict = {}
    for j, key in enumerate(map(tuple, np.round(xy, 6))):
        if key in seen:
            raise TrackError(f"{path}: line {lines[j]}: repeats the point of line "
                             f"{lines[seen[key]]}; allowed: a lap that passes every point once")
        seen[key] = j
    gap, typical = float(seg[-1]), float(np.median(seg[:-1]))
    if gap > max(MAX_CLOSING_GAP_M, 10 * typical):
        raise TrackError(f"{path}: the last point is {gap:.0f} m from the first (points are "
                         f"{typical:.1f} m apart); allowed: a closed centreline, last point "
                         f"within {max(MAX_CLOSING_GAP_M, 10 * typical):.0f} m of the first")
    _check_length(path, float(seg.sum()), ds_m)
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
    if np.max(np.abs(slope)) > MAX_GRADE:
        k = int(np.argmax(np.abs(slope)))
        raise TrackError(f"{path}: grade {100 * slope[k]:.0f} % at s = {s_fine[k]:.0f} m "
                         f"(column elev_m); allowed: at most {100 * MAX_GRADE:.0f} %")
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
    try:
        exists, regular = path.exists(), path.is_file()
    except (OSError, ValueError):           # a name too long, a NUL character
        exists = regular = False
    if exists and not regular:
        raise TrackError(f"{name_or_path}: not a regular file; allowed: a track file")
    if not exists:
        raise TrackError(f"{show(name_or_path, 300)[1:-1]}: no such track file; allowed: a file "
                         "path or one of " + ", ".join(known))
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


def max_speed_profile(track: Track, vehicle: VehicleParams, mass_kg: float,
                      closed: bool = True, cap_mps: np.ndarray | None = None) -> np.ndarray:
    """v_max(s) [m/s], shape (N,): cornering limit, top-speed cap (and a speed cap per node,
    ``cap_mps``) and braking envelope; a stretch that is not a whole lap (``closed`` false)
    brakes for nothing past its end."""
    v2 = np.minimum(cornering_speed(track.curvature_1pm, vehicle, mass_kg),
                    vehicle.top_speed_mps) ** 2
    if cap_mps is not None:
        v2 = np.minimum(v2, np.asarray(cap_mps, dtype=float) ** 2)
    brake = 2.0 * vehicle.max_deceleration_mps2 * track.cell_m
    n = v2.size
    # the slowest point (or the end of a stretch) is never raised by braking: one backward
    # sweep from it, around the loop
    start = int(np.argmin(v2)) if closed else n - 1
    for k in range(1, n if not closed else n + 1):
        i = (start - k) % n
        v2[i] = min(v2[i], v2[(i + 1) % n] + brake[i])
    return np.sqrt(v2)

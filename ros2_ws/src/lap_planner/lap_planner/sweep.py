"""``lap-planner sweep``: a design of experiments over config keys, one Algorithm 1 solve per
point, in processes on this machine (``--workers``) or on a Dask cluster (``--scheduler``).

``DIR/results.csv`` gets one row per point as soon as it is solved (appended, flushed and
synced: a killed sweep loses at most the points in progress), so running the same command
again solves only the points missing from it; ``DIR/sweep.json`` records what the sweep is
(configuration, scenario, design), and a different sweep is refused in that folder. At the end:
``DIR/pareto.csv`` (the points on the front of lap time against energy used, and against the
hottest node), ``pareto.png`` and, over two keys or more, ``heatmap.png``.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from lap_planner.core import sweep as sw
from lap_planner.core.errors import ConfigError, RunError
from lap_planner.core.params import to_mapping
from lap_planner.options import check_available, out_dir, resolve_config, say
from lap_planner.processes import start_worker, stop_pool

MAX_RESULTS_BYTES = 200 * 2 ** 20
PROGRESS_PERIOD_S = 2.0


# the numerical libraries' own thread pools (BLAS, OpenMP, Rust's rayon): each worker gets
# its share of the cores, so that N workers never run N times as many threads as cores
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "RAYON_NUM_THREADS")


class _Local:
    """Points in a pool of processes on this machine."""

    def __init__(self, workers: int):
        self.workers = workers
        share = str(max(1, (os.cpu_count() or 1) // workers))
        saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
        os.environ.update({k: share for k in THREAD_VARIABLES if saved[k] is None})
        try:                                  # spawned workers read them as they start
            self.pool = ProcessPoolExecutor(max_workers=workers,
                                            mp_context=multiprocessing.get_context("spawn"),
                                            initializer=start_worker, initargs=(os.getpid(),))
            # the pool starts a worker per task while none is idle: start them all now
            for fut in [self.pool.submit(time.sleep, 0.05) for _ in range(workers)]:
                fut.result()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)

    def describe(self) -> str:
        return f"{self.workers} local worker process{'es' if self.workers > 1 else ''}"

    def solve(self, cfg, points, thermal, nlp):
        futures = {self.pool.submit(sw.solve_point, cfg, p, thermal, nlp): p for p in points}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()

    def close(self) -> None:
        stop_pool(self.pool)


class _Dask:
    """Points on the Dask cluster whose scheduler is at ``address``."""

    def __init__(self, address: str):
        from distributed import Client
        try:
            self.client = Client(address, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"--scheduler {address}: cannot connect to a Dask scheduler "
                              f"there ({type(exc).__name__}: {exc}); allowed: the address "
                              "of a running scheduler, tcp://HOST:PORT") from None
        self.address = address

    def describe(self) -> str:
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"the Dask cluster at {self.address} ({n} workers)"

    def solve(self, cfg, points, thermal, nlp):
        from distributed import as_completed as dask_completed
        futures = {self.client.submit(sw.solve_point, cfg, p, thermal, nlp, pure=False): p
                   for p in points}
        for fut in dask_completed(list(futures)):
            yield futures[fut], fut.result()

    def close(self) -> None:
        self.client.close()


def _identity(cfg, args, axes) -> dict:
    design = {"axes": [{"key": a.key, "values": [sw.format_value(v) for v in a.values]}
                       for a in axes],
              "random": args.random, "seed": args.seed if args.random else None}
    config = json.dumps(to_mapping(cfg), sort_keys=True, default=str)
    return {"thermal": str(args.thermal), "nlp": args.nlp, "design": design,
            "config_sha256": hashlib.sha256(config.encode()).hexdigest()}


def _claim(out: Path, identity: dict) -> None:
    """Record what this sweep is, or refuse a folder that holds another one."""
    path = out / "sweep.json"
    if path.exists():
        try:
            held = json.loads(path.read_text())
        except (OSError, ValueError):
            held = None
        if held != identity:
            raise ConfigError(f"{path}: this folder holds another sweep (other keys, values, "
                              "scenario or configuration); allowed: the same sweep again, or "
                              "another --out")
        return
    path.write_text(json.dumps(identity, indent=2) + "\n")


def read_results(path: Path, header: list[str]) -> list[dict]:
    """The rows of a results file (typed); a torn last line (a sweep killed as it wrote) is
    dropped from the file. Refuses a file with other columns."""
    if not path.exists():
        return []
    if path.stat().st_size > MAX_RESULTS_BYTES:
        raise ConfigError(f"{path}: {path.stat().st_size} bytes; allowed: at most "
                          f"{MAX_RESULTS_BYTES} (start another --out)")
    text = path.read_text(errors="replace")
    if text and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    reader = csv.reader(io.StringIO(text))
    first = next(reader, None)
    if first is None:
        return []
    if first != header:
        raise ConfigError(f"{path}: columns {','.join(first)[:200]}; allowed: this sweep's "
                          f"{','.join(header)[:200]} (start another --out)")
    return [{k: sw.parse_value(v) for k, v in zip(header, row)} for row in reader
            if len(row) == len(header)]


class _Results:
    """results.csv, appended one synced row at a time."""

    def __init__(self, path: Path, header: list[str]):
        new = not path.exists() or path.stat().st_size == 0
        self.file = path.open("a", newline="")
        self.writer = csv.writer(self.file)
        self.header = header
        if new:
            self._write(header)

    def _write(self, cells) -> None:
        self.writer.writerow(cells)
        self.file.flush()
        os.fsync(self.file.fileno())

    def add(self, point: dict, row: dict) -> None:
        self._write([sw.format_value(point[k]) for k in point] +
                    [sw.format_value(row[f]) for f in sw.RESULT_FIELDS])

    def close(self) -> None:
        self.file.close()


def _write_pareto(path: Path, header: list[str], rows: list[dict], fronts) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["front", *header])
        for name, mask in fronts.items():
            for r in (r for r, m in zip(rows, mask) if m):
                w.writerow([name, *(sw.format_value(r[h]) for h in header)])
    os.replace(tmp, path)


def run(args) -> int:
    from lap_planner.report.plots import plot_sweep
    check_available(args)
    cfg = resolve_config(args)
    axes = [sw.parse_axis(text) for text in args.set]
    sw.check_axes(cfg, axes)
    points = (sw.random_design(axes, args.random, args.seed) if args.random
              else sw.grid(axes))
    keys = [a.key for a in axes]
    header = keys + list(sw.RESULT_FIELDS)
    out = out_dir(args.out)
    _claim(out, _identity(cfg, args, axes))
    path = out / "results.csv"
    done = {sw.point_id({k: r[k] for k in keys}) for r in read_results(path, header)}
    todo = [p for p in points if sw.point_id(p) not in done]
    runner = _Dask(args.scheduler) if args.scheduler else _Local(args.workers)
    results = _Results(path, header)
    say(f"sweep: {len(points)} points over {', '.join(keys)} ({args.thermal}); "
        f"{len(points) - len(todo)} already in {path}; solving {len(todo)} on "
        f"{runner.describe()}")
    t0 = last = time.monotonic()
    failed = 0
    try:
        for k, (point, row) in enumerate(runner.solve(cfg, todo, str(args.thermal), args.nlp),
                                         1):
            results.add(point, row)
            failed += row["status"] != "ok"
            now = time.monotonic()
            if now - last >= PROGRESS_PERIOD_S or k == len(todo):
                rate = k / max(now - t0, 1e-9) * 60
                left = (len(todo) - k) / max(rate, 1e-9)
                say(f"sweep: {k}/{len(todo)} solved ({failed} failed), {rate:.1f} points/min"
                    + (f", about {left:.1f} min left" if k < len(todo) else ""))
                last = now
    except KeyboardInterrupt:
        say(f"sweep: interrupted; the points solved so far are in {path} (run the same "
            "command again to solve the rest)")
        return 130
    except Exception as exc:                  # a worker that died (killed, out of memory)
        raise RunError(f"sweep: a worker failed ({type(exc).__name__}: {exc}); the points "
                       f"solved so far are in {path}: run the same command again") from None
    finally:
        results.close()
        runner.close()
    wanted = {sw.point_id(p) for p in points}
    rows = [r for r in read_results(path, header)
            if sw.point_id({k: r[k] for k in keys}) in wanted]
    fronts = sw.fronts(rows)
    _write_pareto(out / "pareto.csv", header, rows, fronts)
    plots = plot_sweep(out, keys, rows, fronts)
    ok = [r for r in rows if r["status"] == "ok"]
    best = min(ok, key=lambda r: r["lap_time_s"]) if ok else None
    print(f"sweep: {len(rows)} points, {len(ok)} solved, {len(rows) - len(ok)} failed"
          + (f"; fastest {best['lap_time_s']:.3f} s at "
             + ", ".join(f"{k}={sw.format_value(best[k])}" for k in keys) if best else "")
          + f"; wrote {path}, {out / 'pareto.csv'}, " + ", ".join(p.name for p in plots))
    return 0

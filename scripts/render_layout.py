"""Render the panels of a Foxglove layout from a race log, as Foxglove would show them at the
log's end: a picture of what ``docs/foxglove_layout.json`` displays (live or from a file)
where no Foxglove app is at hand.

Plot panels with a time axis draw each series against the log (simulated) time; those with a
``currentCustom`` axis draw the arrays of the topic's last message against its x path; gauges
show the last value between their bounds; the diagnostics panel lists the last status of each
name. Panels are laid out in a grid in the layout's order (not its exact split sizes).

Usage: .venv/bin/python scripts/render_layout.py LOG.mcap [LAYOUT.json] [OUT.png] [AT_S]
(AT_S: draw the layout as it stood at that simulated time; default the log's end)
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

from lap_planner.ros.bag import deserialize, iter_log
from lap_planner.report.plots import pyplot_agg, save_figure

ROOT = Path(__file__).resolve().parents[1]
PART = re.compile(r"^(\w+)(?:\[(\d+|:)\])?$")


def order(node) -> list[str]:
    """Panel ids of a layout tree, first to second."""
    if isinstance(node, str):
        return [node]
    return order(node["first"]) + order(node["second"])


def split(path: str, topics: set[str]) -> tuple[str, list[str]]:
    topic = max((t for t in topics if path.startswith(t + ".")), key=len)
    return topic, path[len(topic) + 1:].split(".")


def read(msg, parts: list[str]):
    """The value at ``parts`` of ``msg``; ``[:]`` maps the rest over a sequence."""
    for k, part in enumerate(parts):
        name, index = PART.match(part).groups()
        msg = getattr(msg, name)
        if index == ":":
            return [read(item, parts[k + 1:]) for item in msg]
        if index is not None:
            msg = msg[int(index)]
    return msg


def main() -> None:
    log = Path(sys.argv[1])
    layout_path = Path(sys.argv[2]) if len(sys.argv) > 2 else ROOT / "docs" / "foxglove_layout.json"
    out = Path(sys.argv[3]) if len(sys.argv) > 3 else ROOT / "docs" / "live_view.png"
    at_ns = float(sys.argv[4]) * 1e9 if len(sys.argv) > 4 else float("inf")
    layout = json.loads(layout_path.read_text())
    messages: dict[str, list] = {}
    for m in iter_log(log):
        if m.log_time_ns <= at_ns:
            messages.setdefault(m.topic, []).append(m)
    topics = set(messages)
    panels = order(layout["layout"])
    plt = pyplot_agg()
    cols = 2
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(13, 3.1 * rows))
    axes = np.ravel(axes)
    for ax, pid in zip(axes, panels):
        cfg = layout["configById"][pid]
        kind = pid.split("!")[0]
        ax.set_title(cfg.get("title", pid), fontsize=9)
        if kind == "Plot":
            for series in cfg["paths"]:
                topic, parts = split(series["value"], topics)
                if cfg.get("xAxisVal") == "currentCustom":
                    last = deserialize(messages[topic][-1])
                    xt, xparts = split(cfg["xAxisPath"]["value"], topics)
                    ax.plot(read(last, xparts), read(last, parts), lw=1, label=series["label"])
                    ax.set_xlabel("s [m]")
                else:
                    msgs = messages[topic]
                    t = np.array([m.log_time_ns for m in msgs]) * 1e-9
                    y = [read(deserialize(m), parts) for m in msgs]
                    ax.plot(t, y, lw=0.8, label=series["label"])
                    ax.set_xlabel("simulated time [s]")
            ax.legend(fontsize=7, loc="best")
        elif kind == "Gauge":
            topic, parts = split(cfg["path"], topics)
            value = read(deserialize(messages[topic][-1]), parts)
            peak = max(read(deserialize(m), parts) for m in messages[topic])
            lo, hi = cfg["minValue"], cfg["maxValue"]
            ax.barh([0], [value - lo], left=lo, color="C1", height=0.4)
            ax.axvline(peak, color="C3", ls="--", label=f"peak so far {peak:.1f}")
            ax.set_xlim(lo, hi)
            ax.set_ylim(-0.5, 0.8)
            ax.set_yticks([])
            ax.text(lo + 0.02 * (hi - lo), 0.4, f"now {value:.1f}", fontsize=11)
            ax.legend(fontsize=7, loc="upper right")
        elif kind == "DiagnosticSummary":
            last = {}
            for m in messages.get(cfg.get("topicToRender", "/diagnostics"), []):
                for s in deserialize(m).status:
                    last[s.name] = s
            lines = [f"[{('OK', 'WARN', 'ERROR', 'STALE')[int.from_bytes(s.level, 'little')]}]"
                     f" {name}: {s.message}" for name, s in last.items()]
            ax.text(0.01, 0.95, "\n".join(lines) or "(none)", va="top", fontsize=8,
                    family="monospace", transform=ax.transAxes, wrap=True)
            ax.set_xticks([])
            ax.set_yticks([])
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    save_figure(fig, axes, out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

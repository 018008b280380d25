"""Hygiene the ROS 2 and Python ecosystems expect: the linter passes on the whole workspace,
and the pure core imports on a machine without ROS 2."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from conftest import REPO


def test_ruff_passes_on_the_workspace():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is installed by scripts/setup.sh (requirements.txt)"
    out = subprocess.run([ruff, "check", "--no-cache", "--output-format", "concise", "."],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


# Refuse rclpy, every ROS 2 message package and lap_msgs_py, then import every core module.
_WITHOUT_ROS = r"""
import importlib, pkgutil, sys
from importlib.abc import MetaPathFinder

ROS = ("rclpy", "rosidl_runtime_py", "lap_msgs_py", "builtin_interfaces", "std_msgs",
       "sensor_msgs", "nav_msgs", "diagnostic_msgs", "trajectory_msgs", "rosgraph_msgs")

class Refuse(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ROS:
            raise ImportError(f"{name} is not installed here")
        return None

sys.meta_path.insert(0, Refuse())
import lap_planner.core as core
names = [m.name for m in pkgutil.walk_packages(core.__path__, "lap_planner.core.")]
for name in names:
    importlib.import_module(name)
leaked = sorted(m for m in sys.modules if m.split(".")[0] in ROS)
assert not leaked, leaked
print(len(names))
"""


def test_core_imports_without_ros():
    out = subprocess.run([sys.executable, "-c", _WITHOUT_ROS], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) >= 15          # every module was walked, not an empty package


# The layers of the README's layout, top to bottom: a module may import its own layer and the
# ones below it, never one above (lazy imports inside functions included).
LAYERS = (("cli", "bench", "sweep", "options", "__main__"), ("ros",), ("report",), ("core",))


def test_imports_point_only_down_the_layers():
    import ast
    pkg = REPO / "ros2_ws" / "src" / "lap_planner" / "lap_planner"
    order = {name: i for i, names in enumerate(LAYERS) for name in names}
    upward = []
    for path in pkg.rglob("*.py"):
        rel = path.relative_to(pkg)
        top = rel.parts[0].removesuffix(".py")
        if top not in order:
            continue                    # resources.py, __init__.py: below everything
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] != "lap_planner" or len(parts) < 2 or parts[1] not in order:
                    continue
                if order[parts[1]] < order[top]:
                    upward.append(f"{rel}: imports {name}")
    assert not upward, upward
    assert order["core"] > order["report"] > order["ros"] > order["cli"]


def test_exchanged_types_simulator_and_conversions_load_no_optimiser():
    code = ("import sys\n"
            "import lap_planner.core.signals, lap_planner.core.simulation\n"
            "import lap_planner.core.online, lap_planner.ros.convert, lap_planner.ros.simulator\n"
            "print(sorted(m for m in ('cvxpy', 'clarabel', 'casadi') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"

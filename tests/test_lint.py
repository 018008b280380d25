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

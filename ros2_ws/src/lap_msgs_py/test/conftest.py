"""lap_msgs_py depends on nothing of lap_planner: its tests run with lap_planner refused."""

import sys
from importlib.abc import MetaPathFinder


class _RefuseLapPlanner(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "lap_planner":
            raise ImportError("lap_msgs_py must not import lap_planner")
        return None


sys.meta_path.insert(0, _RefuseLapPlanner())

"""lap_planner: thermal-aware minimum-lap-time strategy planner for battery-electric race cars."""

__version__ = "0.1.0"

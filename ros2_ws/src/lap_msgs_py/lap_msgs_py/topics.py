"""Topic names of lap_planner (absolute, so remapping works as ROS integrators expect)."""

SETPOINT = "/lap_planner/setpoint"
PLAN = "/lap_planner/plan"
TRACK_POSITION = "/vehicle/track_position"
BATTERY = "/vehicle/battery"
MOTOR_TEMPERATURE_PREFIX = "/vehicle/motor/temperature/"   # + sf, rt, pm, st, wd, ew
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"

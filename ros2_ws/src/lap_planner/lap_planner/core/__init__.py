"""Pure core of lap_planner: numpy, scipy, cvxpy (and casadi for Problem 1); never imports
rclpy or lap_msgs_py. The equations are in ``core.models``; the problems, Algorithm 1, the
plant, the identification and the online planner's logic build on them."""

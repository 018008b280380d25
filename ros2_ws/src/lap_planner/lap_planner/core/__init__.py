"""Pure core of lap_planner: numpy/scipy/cvxpy only; never imports rclpy or lap_msgs_py."""

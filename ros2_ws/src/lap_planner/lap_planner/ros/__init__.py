"""Thin rclpy nodes (planner, simulator, recorder, replayer); arrive with the ROS issue."""

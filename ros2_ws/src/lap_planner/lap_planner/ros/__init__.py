"""Thin rclpy nodes (planner, simulator, recorder, replayer), the message conversions, the
planner's solver process and the MCAP log tools."""

"""lap_msgs_py: the ROS 2 interface of lap_planner that other stacks can depend on alone.

``topics``: topic names, message types, nominal rates and QoS profiles (the table of the
README); ``schema``: the message classes by interface name and their ``ros2msg`` definitions
for MCAP logs. It depends on rclpy and the standard interfaces only, nothing of lap_planner;
the conversions between lap_planner's types and these messages are ``lap_planner.ros.convert``.
"""

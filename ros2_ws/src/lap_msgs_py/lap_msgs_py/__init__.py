"""lap_msgs_py: the one place that knows ROS 2 message types and field names for lap_planner.

This is a skeleton until the ROS issue: it fixes the topic names so that nodes, the recorder
and the documentation share them. Conversions (to_msg/from_msg) arrive with the nodes.
"""

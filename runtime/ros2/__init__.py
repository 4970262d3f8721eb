"""ROS 2 interop: agents as rclpy nodes, stacks over ROS 2, recordings as ROS 2 CDR in MCAP.

`messages` is the mapping from port types to standard ROS 2 messages (a registry, like the port
types: `register_mapping`); it imports no rclpy, so a recording (`runtime run --record`) works
without ROS 2 installed. The modules that talk to a ROS 2 graph import rclpy, which comes with
the `agentpkg[ros2]` extra or a ROS 2 of your own (docs/ros2.md). Imports runtime and manifests,
never client (except the CLI commands, which resolve agents).
"""

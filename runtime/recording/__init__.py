"""Recordings: `runtime run ... --record FILE.mcap` writes every wire's messages as ROS 2 CDR in MCAP.

`recorder.Recorder` owns the file (channels, schemas, the time line, metadata, the atomic write);
`feeds` holds how each transport hands it the messages (a tap on the in-process bus; one on the
wire data keys for node processes). docs/recording.md says what a recording holds. Imports
runtime.ros2's message table (no rclpy) and runtime.transport's wire format; nothing imports it
but the transports and `runtime run`, and only when a run records.
"""

"""Zenoh and ROS 2 I/O: the JSON payloads, the ROS 2 CDR encodings and key layouts, the one Zenoh session."""

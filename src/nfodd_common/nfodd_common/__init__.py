"""Shared constants, topic names and parameter metadata of the nfodd packages (no ROS imports)."""

"""Readers: point cloud files and robot logs (ROS bags), each in its own module."""

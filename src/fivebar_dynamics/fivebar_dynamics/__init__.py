"""Rigid-body dynamics and forward simulation of the five-bar (no rclpy)."""

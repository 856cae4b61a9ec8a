"""Declarative parameter specs of the fivebar nodes and their rclpy binding."""

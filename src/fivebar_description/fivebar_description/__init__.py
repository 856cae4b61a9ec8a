"""The five-bar as URDF, its four joint angles and RViz markers (model modules: no rclpy)."""

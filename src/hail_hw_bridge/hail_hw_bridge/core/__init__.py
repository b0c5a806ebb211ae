"""Bridge cores: plain Python, no rclpy (scaling, command clamp, filters, thermal, watchdog)."""

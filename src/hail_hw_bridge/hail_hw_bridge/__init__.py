"""hail_hw_bridge."""

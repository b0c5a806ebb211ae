"""hail_sim."""

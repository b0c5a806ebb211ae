"""hail_supervisor."""

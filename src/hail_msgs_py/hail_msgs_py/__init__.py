"""hail_msgs_py."""

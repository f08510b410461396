"""ROS-free command-line tools around the core (run with ``python -m flexgantry_ros.cli.<tool>``)."""

"""ROS-free numerical core: plant, trajectories, calibration maths.

Nothing under this package imports rclpy; ``test/core/test_core_is_ros_free.py`` checks that. Every physical
quantity is in SI units (m, s, rad, kg, N).
"""

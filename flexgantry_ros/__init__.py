"""flexgantry_ros: emulated gantry testbench with compliant joints, and its calibration.

``flexgantry_ros.core`` is plain numpy/scipy (no rclpy); ``flexgantry_ros.nodes`` holds the thin rclpy nodes;
``flexgantry_ros.bringup`` starts the suite as processes (the main job and the benchmark).
"""

__version__ = "0.1.0"

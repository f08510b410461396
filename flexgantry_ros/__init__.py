"""flexgantry_ros: emulated gantry testbench with compliant joints, and its calibration.

Layers, each importing only those below it (``test/core/test_layers.py``): ``cli`` (command lines), ``bringup``
(starts the suite as processes: the runner, launch files, benchmarks), ``nodes`` (thin rclpy nodes), ``processes``
(the process and DDS environment they share), and ``core`` (plain numpy/scipy, no rclpy).
"""

__version__ = "0.1.0"

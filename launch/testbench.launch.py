"""The whole emulated testbench of one configuration, as ``flexgantry-experiment`` runs it::

    ros2 launch flexgantry_ros testbench.launch.py configuration:=1b [experiment:=sweep] [seed:=3] [p1:=1.673]

The nodes (executable, name, namespace), the params files each reads in order and the parameters set on top come
from the testbench's one description (``flexgantry_ros.core.testbench``), from which the runner starts its processes
too; ``flexgantry_ros.bringup.testbench_launch`` checks the arguments (``ros2 launch ... --show-args`` lists them).
The sim clock waits until every node has reported before its first step, so the same seed gives the runner's
result; the calibration writes it into ``<output_dir>/results`` and publishes it on ``/calibration/result``.
Stop the testbench with Ctrl-C once the result is in.
"""

from launch import LaunchDescription

from flexgantry_ros.bringup.launch_actions import launch_description
from flexgantry_ros.bringup.testbench_launch import ARGUMENTS, launch_testbench


def generate_launch_description() -> LaunchDescription:
    return launch_description(ARGUMENTS, launch_testbench)

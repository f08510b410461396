"""The real testbench's bring-up: twincat_bridge on your PLC and the calibration on its streams::

    ros2 launch flexgantry_ros real_testbench.launch.py bridge_params:=my_twincat_bridge.yaml [design:=1a.yaml]
        [profile:=step|sweep] [dwells:=positions|phases] [laser:=topic|export] [output_dir:=...]

The nodes, their params files and the parameters set on top come from the bring-up's one description
(``flexgantry_ros.core.real_testbench``); ``flexgantry_ros.bringup.real_testbench_launch`` checks the arguments
(``ros2 launch ... --show-args`` lists them) and refuses a missing or unreadable ``bridge_params`` with one line.
Everything runs on wall time, the stamps being the PLC's. With the dwells from the positions the calibration cannot
see the experiment's end: ``ros2 service call /calibration/fit std_srvs/srv/Trigger`` once the machine has finished
gives the result (``<output_dir>/results``, ``/calibration/result``); ``ros2 service call
/twincat_bridge/write_correction std_srvs/srv/Trigger`` writes a sweep's table into the PLC and reads it back.
"""

from launch import LaunchDescription

from flexgantry_ros.bringup.launch_actions import launch_description
from flexgantry_ros.bringup.real_testbench_launch import ARGUMENTS, launch_real_testbench


def generate_launch_description() -> LaunchDescription:
    return launch_description(ARGUMENTS, launch_real_testbench)

"""What the suite's nodes, its bags and its readers agree on: joint names and topic names, defined once.

Every stream is a standard message (doc/design.md "Nodes and topics"); a node's private topics (``~/...``) resolve under
its name, so the names here are the fully qualified ones a bag or a second tool sees.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

#: The gantry's joints, as named in every JointState of the suite: the Y drives x1, x2 and the X slide x3.
GANTRY_JOINTS = ("y1", "y2", "x3")
#: The two Y drives, in the order of Eq. 1's x1, x2 (the laser reads their ground truth, the calibration their
#: encoders).
Y_AXES = ("y1", "y2")

#: The trajectory generator's setpoints (sensor_msgs/JointState, all three joints).
SETPOINT_TOPIC = "/setpoint"
#: The trajectory generator's phase events (diagnostic_msgs/DiagnosticArray).
PHASE_TOPIC = "/trajectory_generator/phase"
#: The laser interferometer's yaw readings (geometry_msgs/Vector3Stamped, z = yaw).
YAW_TOPIC = "/laser_interferometer/yaw"
#: Every drive's encoder readings (sensor_msgs/JointState), by joint: ``joint_states`` in the axis's namespace.
JOINT_STATE_TOPICS: Mapping[str, str] = MappingProxyType({axis: f"/{axis}/joint_states" for axis in GANTRY_JOINTS})
#: The Y drives' encoder readings, which the calibration reads, by joint.
ENCODER_TOPICS: Mapping[str, str] = MappingProxyType({axis: JOINT_STATE_TOPICS[axis] for axis in Y_AXES})
#: Every drive's true position (sensor_msgs/JointState), emulator only (what the laser sees), by joint.
GROUND_TRUTH_TOPICS: Mapping[str, str] = MappingProxyType({axis: f"/{axis}/ground_truth" for axis in GANTRY_JOINTS})
#: The calibration's identified pivot distance (std_msgs/Float64, m).
PIVOT_DISTANCE_TOPIC = "/calibration/pivot_distance"
#: The calibration's full result (diagnostic_msgs/DiagnosticArray).
RESULT_TOPIC = "/calibration/result"
#: The calibration's angular correction table (std_msgs/Float64MultiArray), which the generator applies.
CORRECTION_TABLE_TOPIC = "/calibration/correction_table"
#: Status of drives and nodes (diagnostic_msgs/DiagnosticArray), the ROS convention's topic.
DIAGNOSTICS_TOPIC = "/diagnostics"
#: Under sim time, how far each node has computed (std_msgs/Header: stamp and the node's name).
PROGRESS_TOPIC = "/sim_progress"
#: Simulated time (rosgraph_msgs/Clock).
CLOCK_TOPIC = "/clock"

"""The QoS profiles of the whole suite, one per kind of traffic (doc/reference.md: topic table).

Streams are read by stamp and must not lose samples, so they are reliable with a deep history: the depth bounds
what a writer can still resend when a delivery is lost, and what a reader can hold while it is busy. They are
transient local too: discovery matches a writer and a reader at different moments on the two sides, so a reader
that already sees its writer (and has let the sim_clock start) may be matched by the writer seconds later, under
load; a volatile writer would never send it what it published meanwhile, and the reader would wait for those
stamps for ever (or, once the sim_clock gave up on it, compute from a stream that starts late). A transient-local
writer sends its history on matching, so every reader gets every stream from its first sample. The sim_clock
keeps every stream within its ``lag`` of its readers, so 10000 samples (1000 s at 10 Hz) leave a wide margin; a
JointState sample is about 100 bytes, so the history stays within a few MB. Results and the phase schedule are
transient local for the same reason and so that a subscriber that joins late still gets them.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _reliable_transient_local(depth: int) -> QoSProfile:
    """Reliable, transient local, keep last ``depth``: every profile of the suite (see module docstring)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: Sensor and state streams (JointState, yaw): reliable, transient local, depth 10000.
SENSOR_STREAM = _reliable_transient_local(10000)

#: Setpoint commands to the drives: reliable, transient local, depth 10000 (a stream read by stamp like the sensors).
COMMAND_STREAM = SENSOR_STREAM

#: The experiment's phase schedule: every event matters and a late subscriber needs the ones it missed.
EVENTS = _reliable_transient_local(1000)

#: Results that late joiners need (identified d_G, full result): reliable, transient local, depth 1.
LATCHED = _reliable_transient_local(1)

#: /clock as the sim_clock publishes it; rclpy's time source subscribes best effort, depth 1.
CLOCK = _reliable_transient_local(1)

#: Progress reports of the nodes to the sim_clock. Only the latest per node counts, but with depth 1 Fast DDS
#: (2.14, rmw_fastrtps 8) was seen to hold back the newest sample for seconds after a burst of updates; a deeper
#: history delivers every report in order. Transient local: the first report is made before the clock matches.
PROGRESS = _reliable_transient_local(100)


#: The node name rmw reports for an endpoint whose participant's node names are not discovered yet.
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"

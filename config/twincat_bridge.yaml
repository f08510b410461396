# The params file of twincat_bridge on the real testbench, to copy and edit (doc/user_guide.md "On the real testbench").
# Set your PLC's address and your symbol names, and start the bridge with
#   ros2 run flexgantry_ros twincat_bridge --ros-args --params-file my_twincat_bridge.yaml
# The symbol names here are those of the example declaration GVL_Flexgantry in doc/user_guide.md; every parameter the bridge
# takes, with its unit and range, is in doc/reference.md (twincat_bridge) and `twincat_bridge --help`.
/twincat_bridge:
  ros__parameters:
    ams_net_id: "5.80.201.232.1.1"   # the PLC runtime's AMS Net ID (TwinCAT: System > Routes); a route to this host
    ip: "192.168.0.10"               # the PLC's IP address (its ADS router, TCP 48898)
    port: 851                        # the first TwinCAT 3 PLC
    cycle_time: 0.01                 # s between sum reads (wall time)
    position_unit: "mm"              # unit of the PLC's positions, velocities (per s) and tables
    effort_scale: 1.0                # N per PLC unit (1 for a force in N; the force constant for a current in A)
    y1:
      position: "GVL_Flexgantry.fY1Position"
      velocity: "GVL_Flexgantry.fY1Velocity"
      effort: "GVL_Flexgantry.fY1Force"
      moving: "GVL_Flexgantry.bY1Moving"
      compensation_enabled: "GVL_Flexgantry.bY1CompensationOn"
      table: "GVL_Flexgantry.aY1Compensation"
      table_parameter: "GVL_Flexgantry.stY1CompensationParameter"
    y2:
      position: "GVL_Flexgantry.fY2Position"
      velocity: "GVL_Flexgantry.fY2Velocity"
      effort: "GVL_Flexgantry.fY2Force"
      moving: "GVL_Flexgantry.bY2Moving"
      compensation_enabled: "GVL_Flexgantry.bY2CompensationOn"
      table: "GVL_Flexgantry.aY2Compensation"
      table_parameter: "GVL_Flexgantry.stY2CompensationParameter"
    x3:
      position: "GVL_Flexgantry.fX3Position"
      velocity: "GVL_Flexgantry.fX3Velocity"
      effort: "GVL_Flexgantry.fX3Force"
    timestamp:
      symbol: "GVL_Flexgantry.nTimestamp"   # the values' time, written in the same task cycle
      unit: "ns"                            # ns, 100ns, us or ms
      epoch: "dc"                           # dc (2000-01-01), filetime (1601-01-01), unix, or first_sample
      offset: 0.0                           # s added to every stamp (the PLC clock against this host's)

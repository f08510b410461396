<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of flexgantry_ros (Fast DDS 2.14, ROS 2 Jazzy's rmw_fastrtps_cpp): every participant on this
  machine only, with no socket on any address but 127.0.0.1.

  Transports: shared memory, and UDPv4 restricted to the loopback. Discovery: unicast to the well-known ports of
  127.0.0.1 (participant ids 0..31 of the domain), no multicast.

  Use it with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (or unset), not LOCALHOST: for LOCALHOST rmw_fastrtps_cpp
  adds a shared-memory and an unrestricted UDPv4 transport of its own to the profile's, whose sockets are bound to
  0.0.0.0 and to the network card's address.

    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix flexgantry_ros)/share/flexgantry_ros/config/fastdds_loopback.xml
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT

  The suite's own entry points apply it themselves when the user has chosen neither a profile nor a discovery range
  other than LOCALHOST.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>flexgantry_shm</transport_id>
        <type>SHM</type>
        <!-- Room for a whole clock step of samples (issue 13: 20 s steps, a lag of 40 s). With Fast DDS's defaults
             (a 512 KiB segment per participant, 512 messages in a reader's port) the bursts of the drives and the
             laser overflowed the calibration's port now and then; the reliable writers resent the lost samples
             only after their next heartbeat, and the run stood still for 2.5 to 3.3 s (measured: 2 of 10 runs
             with such a pause, none in 20 with these sizes, counted from a scratch timeline of the phase
             events). Costs 4.4 MiB of /dev/shm per participant. -->
        <segment_size>4194304</segment_size>
        <port_queue_capacity>8192</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>flexgantry_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <!-- Fast DDS's default is 4: a fifth process on the domain would not be found by the others. 32 is what
             rmw_fastrtps_cpp uses for LOCALHOST. -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="flexgantry_loopback" is_default_profile="true">
      <rtps>
        <builtin>
          <!-- A unicast discovery locator of its own keeps Fast DDS from adding the multicast one (239.255.0.1). -->
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
        <userTransports>
          <transport_id>flexgantry_shm</transport_id>
          <transport_id>flexgantry_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>

<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS 2.14 profile that keeps all DDS traffic on this host and binds every socket to
  127.0.0.1 (load it with FASTRTPS_DEFAULT_PROFILES_FILE; the FASTDDS_ name is ignored by 2.14).
  - Used with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (project rule). Under LOCALHOST rmw_fastrtps
    (Jazzy) appends its own SHM and UDPv4 transports to these, the UDPv4 one with no whitelist, and
    Fast DDS binds that transport's two send-only sockets on 0.0.0.0 and on the interface address
    (ephemeral ports; measured, docs/ros_stack.md, "Loopback only: what binds where"). No setting in
    this file reaches that transport; every receiving socket stays on 127.0.0.1.
  - builtin transports off; metatraffic unicast on 127.0.0.1 and no multicast locator, so no
    multicast socket (Fast DDS adds 239.255.0.1 only when both metatraffic lists are empty);
  - transports: SHM and UDPv4 whitelisted to 127.0.0.1 (the whitelist also binds the UDPv4
    send socket to 127.0.0.1). User data travels on UDPv4 127.0.0.1 because
    defaultUnicastLocatorList names only that locator: with SHM data locators (that list
    removed) a 16-robot lockstep LPAC run here went 2.4-3.2 -> 1.4 steps/s;
  - initial peer 127.0.0.1 with maxInitialPeersRange 160: unicast discovery probes this many
    participant ports on 127.0.0.1 (the rmw's LOCALHOST value of 32 caps a domain at ~32 processes);
  - mutation_tries 160: a participant whose port is taken tries the next one this many times. Fast
    DDS's default of 100 left the 102nd process of a domain alone (measured). Together they let 160
    participants of one domain on this host discover each other; the launcher refuses more
    (scripts/ros_env.py: profile_participant_limit). Past ~120 participants the ports reach into
    the next domain's range, which the launcher then claims too.
  - receiveBufferSize 4 MiB on the UDPv4 transport (Linux caps it at net.core.rmem_max; Fast DDS
    goes on with the capped size). With the default 208 KB, the bag recorder lost 1-5 of a 4-robot
    run's ~70 KB observations to dropped fragments, and 2 of 4 starts of 128 robots on 2 cores froze
    in discovery for ~280 s; with 4 MiB, none of either (docs/ros_stack.md, "Receive buffers").
  - data writers: no heartbeat piggyback. A reliable writer whose KEEP_LAST history is full (every
    one after its first `depth` samples) adds a HEARTBEAT to each DATA, and every reader answers with
    an ACKNACK: on an 8-robot LPAC run 0.89 heartbeats and 0.46 acknacks per DATA, 27% of all
    datagrams. Without it the writers send their periodic heartbeat (every 3 s, Fast DDS's default),
    and a lost sample is repaired within that period instead of at the next write. 32 robots, exact
    LPAC: the DDS threads' CPU per robot-step fell from 7.1-9.8 to 4.0-4.8 ms (docs/ros_stack.md,
    "Heartbeats"); a 0.5 s period on every writer gave most of that back (6.4 and 7.4 ms, two runs).
  - GNN writers (/robot_<i>/gnn, one profile per topic: rmw_fastrtps gives a publisher the profile named
    after its topic): the same, with a 1 s heartbeat period. A new reader that missed the first push of a
    transient-local writer's history waits for that heartbeat; robots subscribe to a peer's GNN topic
    runtime.subscription_lead_steps (3) steps ahead of its coming in range, which covers 1 s at this
    host's step rates (docs/ros_stack.md, "Subscription lead"). Written by scripts/ros_env.py
    write_gnn_writer_profiles(); a test checks the block against it.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>coverage_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>coverage_udp_loopback</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>160</maxInitialPeersRange>
        <receiveBufferSize>4194304</receiveBufferSize>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="coverage_loopback_participant" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>coverage_shm</transport_id>
          <transport_id>coverage_udp_loopback</transport_id>
        </userTransports>
        <builtin>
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
          <mutation_tries>160</mutation_tries>
        </builtin>
        <defaultUnicastLocatorList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>

    <data_writer profile_name="coverage_loopback_writer" is_default_profile="true">
      <qos>
        <disable_heartbeat_piggyback>true</disable_heartbeat_piggyback>
      </qos>
    </data_writer>
    <!-- BEGIN gnn writer profiles: generated by scripts/ros_env.py gnn_writer_profiles() -->
    <data_writer profile_name="/robot_0/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_1/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_2/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_3/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_4/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_5/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_6/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_7/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_8/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_9/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_10/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_11/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_12/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_13/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_14/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_15/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_16/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_17/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_18/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_19/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_20/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_21/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_22/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_23/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_24/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_25/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_26/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_27/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_28/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_29/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_30/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_31/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_32/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_33/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_34/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_35/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_36/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_37/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_38/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_39/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_40/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_41/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_42/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_43/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_44/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_45/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_46/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_47/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_48/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_49/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_50/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_51/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_52/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_53/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_54/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_55/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_56/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_57/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_58/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_59/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_60/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_61/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_62/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_63/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_64/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_65/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_66/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_67/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_68/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_69/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_70/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_71/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_72/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_73/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_74/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_75/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_76/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_77/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_78/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_79/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_80/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_81/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_82/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_83/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_84/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_85/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_86/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_87/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_88/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_89/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_90/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_91/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_92/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_93/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_94/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_95/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_96/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_97/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_98/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_99/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_100/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_101/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_102/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_103/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_104/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_105/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_106/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_107/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_108/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_109/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_110/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_111/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_112/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_113/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_114/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_115/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_116/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_117/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_118/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_119/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_120/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_121/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_122/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_123/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_124/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_125/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_126/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_127/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_128/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_129/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_130/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_131/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_132/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_133/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_134/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_135/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_136/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_137/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_138/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_139/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_140/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_141/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_142/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_143/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_144/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_145/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_146/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_147/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_148/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_149/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_150/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_151/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_152/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_153/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_154/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_155/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_156/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_157/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_158/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <data_writer profile_name="/robot_159/gnn">
      <qos><disable_heartbeat_piggyback>true</disable_heartbeat_piggyback></qos>
      <times><heartbeatPeriod><sec>1</sec><nanosec>0</nanosec></heartbeatPeriod></times></data_writer>
    <!-- END gnn writer profiles -->
  </profiles>
</dds>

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
    "Heartbeats"); a 0.5 s period gave most of that back (6.4 and 7.4 ms, two runs). A new late-joining
    reader can wait as long for a transient-local writer's history, so robots subscribe to a peer's
    GNN topic runtime.subscription_lead_steps steps ahead (docs/ros_stack.md, "Subscription lead").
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
  </profiles>
</dds>

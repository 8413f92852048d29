<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS 2.14 profile of the launcher's discovery server (`--discovery server`,
  scripts/swarm/discovery.py), given to `fast-discovery-server -x`. The launcher writes a copy per run
  with @PORT@ replaced by the server's free UDP port on 127.0.0.1.
  - Why a profile at all: the tool ignores FASTRTPS_DEFAULT_PROFILES_FILE, and without one it bound
    0.0.0.0:<port>, 0.0.0.0:7411 (domain 0's data port) and the interface address (measured,
    docs/ros_stack.md, "Participants per host"). With this one every socket is on 127.0.0.1.
  - A profile given with -x overrides the command line: without discoveryProtocol SERVER and the
    prefix of server 0 (the one ROS_DISCOVERY_SERVER=127.0.0.1:PORT names), the tool started a
    SIMPLE participant.
  - 4 MiB socket buffers: the server is the hub every client sends to (the kernel caps them at
    net.core.rmem_max / wmem_max).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>coverage_server_udp_loopback</transport_id>
        <type>UDPv4</type>
        <receiveBufferSize>4194304</receiveBufferSize>
        <sendBufferSize>4194304</sendBufferSize>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="coverage_discovery_server" is_default_profile="true">
      <rtps>
        <prefix>44.53.00.5f.45.50.52.4f.53.49.4d.41</prefix>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>coverage_server_udp_loopback</transport_id>
        </userTransports>
        <builtin>
          <discovery_config>
            <discoveryProtocol>SERVER</discoveryProtocol>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
                <port>@PORT@</port>
              </udpv4>
            </locator>
          </metatrafficUnicastLocatorList>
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
  </profiles>
</dds>

<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of spanmorph_ros (2.14 as in the Jazzy wheels, 3.x as in Kilted): every socket on
  loopback. spanmorph_ros/ros/dds.py applies it when ROS_AUTOMATIC_DISCOVERY_RANGE is LOCALHOST, the
  default, and no profile of the user's is set.

  It does what rmw_fastrtps does for LOCALHOST (participant.cpp, jazzy): no multicast, 127.0.0.1 as the
  initial peer over 32 participant ports, SHM and UDPv4 transports; and it restricts UDPv4 to
  127.0.0.1, which rmw does not: under LOCALHOST rmw adds an unrestricted UDPv4 transport whose
  sockets bind 0.0.0.0 and every interface. dds.py therefore initialises rcl with SYSTEM_DEFAULT,
  the range for which rmw leaves the transports and discovery to this profile.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>spanmorph_udp_loopback</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaces>
          <allowlist>
            <interface name="127.0.0.1"/>
          </allowlist>
        </interfaces>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>spanmorph_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="spanmorph_loopback" is_default_profile="true">
      <rtps>
        <builtin>
          <!-- a unicast locator without address or port: the default multicast locator is not created;
               the port is the well-known one, the address the transport's (127.0.0.1) -->
          <metatrafficUnicastLocatorList>
            <locator><udpv4/></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports>
          <transport_id>spanmorph_udp_loopback</transport_id>
          <transport_id>spanmorph_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>

<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile: UDPv4 bound to 127.0.0.1 only, no shared memory, no multicast.
     Used with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (lap_planner.ros.race.ros_environment,
     scripts/env.sh), which leaves the transports to this profile; with LOCALHOST rmw_fastrtps
     adds a shared-memory transport of its own whatever the profile says, and a process
     SIGKILLed inside a shared-memory port froze its peers (README "DDS on this machine").
     Discovery: unicast to the initial peers 127.0.0.1, participant ids 0-31 of the domain. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="localhost_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>

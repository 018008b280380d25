<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile: UDPv4 on the loopback interface only (127.0.0.1), no shared memory.
     Shared memory was dropped (2026-12-20): a process SIGKILLed while it held its shared-memory
     port could block the publishers writing to it (the simulator froze at the instant the
     fault race killed the planner, in 2 of 3 test-suite runs; a publisher alone stalled 1.0 s
     after subscribers were killed, 0.33 s at most over UDP). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="localhost_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>

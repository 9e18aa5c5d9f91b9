<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile that keeps every socket of a halfcar node on the loopback interface.

  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keeps traffic on this machine, but Fast DDS still
  binds its unicast and discovery sockets to 0.0.0.0 (it listens on every interface). With
  this profile the nodes use shared memory between processes, and UDP only on 127.0.0.1:
  discovery by unicast to the loopback peers (no multicast), data on 127.0.0.1.

    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix halfcar_sim)/share/halfcar_sim/config/fastdds_localhost.xml
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT   # let the profile decide, as below

  (With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST the rmw adds its own sockets on 0.0.0.0 on
  top of the profile; SYSTEM_DEFAULT leaves the discovery to this file, which is stricter.)
  The launch files do this when their argument localhost:=true (the default);
  halfcar_sim.dds.loopback_environment() gives the same variables for a shell or a test.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>halfcar_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>halfcar_loopback</transport_id>
        <type>UDPv4</type>
        <!-- discovery by unicast reaches participant ids 0..31 on this machine -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="halfcar_localhost" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>halfcar_shm</transport_id>
          <transport_id>halfcar_loopback</transport_id>
        </userTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
  </profiles>
</dds>

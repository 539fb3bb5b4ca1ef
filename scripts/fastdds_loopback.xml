<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS (rmw_fastrtps_cpp, Fast DDS 2.14) default participant profile for ROS nodes
     that must be reachable by a non-ROS DDS participant (cyclonedds) on this machine:
       FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/scripts/fastdds_loopback.xml   (ros_env.sh sets it)
     With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone, Fast DDS announces only the
     machine's non-loopback address (e.g. udp/192.0.2.2:<port>) as its unicast locators;
     ROS-to-ROS still works (shared memory), but a Cyclone participant confined to `lo`
     finds "no unicast address" and never matches. These lists add 127.0.0.1 (ports 0:
     Fast DDS fills in the RTPS well-known ports). rmw still applies LOCALHOST on top. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="agv_loopback" is_default_profile="true">
    <rtps>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>

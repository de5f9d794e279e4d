<?xml version="1.0" encoding="UTF-8" ?>
<!--
  voxpose Fast DDS profile for a deployment over several hosts (docs/DEPLOYMENT.md), on every
  host:   export FASTDDS_DEFAULT_PROFILES_FILE=/path/to/voxpose/config/fastdds_multihost.xml

  - UDPv4 between hosts, on every interface (no whitelist: the project's fastdds.xml binds
    loopback only and cannot leave the host). To keep DDS on one camera network, give a
    per-host copy of this file an <interfaceWhiteList> with that interface's address.
  - Shared memory (16 MB segment) between the processes of one host, e.g. camera drivers and
    the carver: 6 x 640x480 mono8 at 30 Hz is 55 MB/s, which loopback UDP delivers late on a
    busy host. Fast DDS uses it only towards participants on the same host; across hosts (and
    across network namespaces: tests/test_multihost.py checks the veth counters) it is UDP.
  - Socket buffers of 8 MB (send and receive). A 640x480 image is 300 KB and a carved
    VoxelGrid ~40-60 KB; the kernel's 212 KB default receive buffer overflows after less than
    one image, and each overflow costs a fragment and a repair round trip of the reliable
    protocol. The kernel caps these at net.core.rmem_max / net.core.wmem_max: raise both to at
    least 8388608 on every host (docs/DEPLOYMENT.md).
  - maxMessageSize 65500: the largest UDP datagram; larger messages go as DDS fragments of this
    size (the IP layer then splits each datagram to the link's MTU).
  - Discovery is not set here: ROS_STATIC_PEERS (the other hosts' addresses, ';'-separated)
    and ROS_AUTOMATIC_DISCOVERY_RANGE (LOCALHOST: no multicast, only this host and the static
    peers) select it, as in any ROS 2 system.
  Works with Fast DDS 3.x (Kilted).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>voxpose_shm</transport_id>
        <type>SHM</type>
        <segment_size>16777216</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>voxpose_udp_multihost</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>8388608</sendBufferSize>
        <receiveBufferSize>8388608</receiveBufferSize>
        <maxMessageSize>65500</maxMessageSize>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="voxpose_multihost_participant" is_default_profile="true">
      <rtps>
        <sendSocketBufferSize>8388608</sendSocketBufferSize>
        <listenSocketBufferSize>8388608</listenSocketBufferSize>
        <userTransports>
          <transport_id>voxpose_shm</transport_id>
          <transport_id>voxpose_udp_multihost</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>

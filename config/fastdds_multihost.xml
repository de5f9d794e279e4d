<?xml version="1.0" encoding="UTF-8" ?>
<!--
  voxpose Fast DDS profile for a deployment over several hosts (docs/DEPLOYMENT.md):
      export FASTDDS_DEFAULT_PROFILES_FILE=/path/to/voxpose/config/fastdds_multihost.xml

  - UDPv4 only: no shared memory. Shared memory cannot cross hosts, and leaving it out means
    every process talks over the same, tested path (on one host the project's fastdds.xml,
    shared memory plus loopback UDP, is faster). TCP is not used (no wheel needs it).
  - Socket buffers of 8 MB (send and receive). A 640x480 mono8 image is 300 KB, 6 of them at
    30 Hz are 55 MB/s; a carved VoxelGrid is ~40 KB. The kernel's 212 KB default receive
    buffer overflows after less than one image, and each overflow costs a whole DDS fragment
    and then a repair round trip of the reliable protocol. The kernel caps these values at
    net.core.rmem_max / net.core.wmem_max: raise both to at least 8388608 on every host
    (docs/DEPLOYMENT.md), else Fast DDS takes what the cap allows.
  - maxMessageSize 65500: the largest UDP datagram; messages larger than that are sent as DDS
    fragments of this size (IP then splits each datagram to the link's MTU).
  - No interface whitelist: the participants use every interface of the host (or network
    namespace). To keep DDS on one camera network, add an <interfaceWhiteList> with that
    interface's address to a per-host copy of this file.
  - Discovery is not set here: ROS_STATIC_PEERS (the other hosts' addresses) and
    ROS_AUTOMATIC_DISCOVERY_RANGE (LOCALHOST, SUBNET, OFF) select it, as in any ROS 2 system.
  Works with Fast DDS 3.x (Kilted).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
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
          <transport_id>voxpose_udp_multihost</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>

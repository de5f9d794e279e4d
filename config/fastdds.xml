<?xml version="1.0" encoding="UTF-8" ?>
<!--
  voxpose Fast DDS profile (FASTDDS_DEFAULT_PROFILES_FILE). voxpose_ros.runtime and
  `voxpose launch` select it unless the user has set that variable.

  Why: the default shared-memory segment (512 KB) cannot hold a few 640x480 images in flight,
  so Fast DDS drops 26-72 % of them. A 16 MB segment carries 6 cameras at 30 Hz without loss.
  UDPv4 stays as the fallback between processes that cannot share memory, bound to the loopback
  interface only: nothing leaves the machine. The builtin transports are off so that these two
  are the only ones. Works with Fast DDS 2.x (Jazzy) and 3.x (Kilted).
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
        <transport_id>voxpose_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="voxpose_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>voxpose_shm</transport_id>
          <transport_id>voxpose_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>

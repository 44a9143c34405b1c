<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for the OFF-EMMA graph on ONE machine (offemma-graph points
  FASTRTPS_DEFAULT_PROFILES_FILE at it for its children unless the variable is already set).

  Shared memory only, with a segment large enough for whole 1920x1200 rgb8 frames (6.9 MB):
  with the builtin transports (UDPv4 + 512 KB SHM segments) a raw frame is cut into ~64 KB
  fragments and one lost fragment loses the frame. See docs/graph.md for the
  measurements. Peers on other hosts cannot reach a participant with this profile: use
  config/fastdds_udp.xml (or no profile) where RViz or a recorder runs elsewhere.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>offemma_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="offemma_shm_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>offemma_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>

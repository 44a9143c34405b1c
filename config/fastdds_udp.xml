<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for a graph whose peers may be on other hosts: UDPv4 with socket buffers
  as large as the kernel allows (net.core.rmem_max / wmem_max cap them), plus shared memory
  for local peers. Compared with the SHM-only profile in docs/graph.md.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>offemma_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>offemma_shm_local</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="offemma_udp_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>offemma_shm_local</transport_id>
        <transport_id>offemma_udp</transport_id>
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

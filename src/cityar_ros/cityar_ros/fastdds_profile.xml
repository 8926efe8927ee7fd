<?xml version="1.0" encoding="UTF-8"?>
<!-- FastDDS participant profile for the CityAR graph: a 16 MB shared-memory segment so 720p
     images travel in a few ms (docs/PLATFORM.md: 23 ms mean with the default segment, 4.7 ms with this),
     with UDPv4 beside it for discovery and for peers on other hosts. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cityar_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>cityar_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cityar_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>cityar_shm</transport_id>
        <transport_id>cityar_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>

<?xml version="1.0" encoding="UTF-8" ?>
<!--
  vcs_ibvs's Fast DDS profile: the default transports (shared memory and UDPv4), with a
  shared-memory segment of 4 MiB instead of Fast DDS's 512 KiB.

  Each participant sends its messages from its own segment. Two raw 640x480 mono8 images
  (300 KiB each) in flight do not fit in 512 KiB: the second write fails, a reliable reader
  gets the image only after the repair (about 12 ms later), a best-effort reader never.
  4 MiB holds a pair of bgr8 640x480 images with room to spare; raise segment_size for bigger
  images (at least three images' worth of the largest).

  The package's programs use this file when FASTRTPS_DEFAULT_PROFILES_FILE and
  FASTDDS_DEFAULT_PROFILES_FILE are both unset and the rmw is Fast DDS (docs/perception.md,
  "Raw images and Fast DDS"). A camera driver that publishes raw images needs it too:
  FASTRTPS_DEFAULT_PROFILES_FILE=<this file>.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>vcs_ibvs_shm</transport_id>
      <type>SHM</type>
      <segment_size>4194304</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>vcs_ibvs_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="vcs_ibvs_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>vcs_ibvs_shm</transport_id>
        <transport_id>vcs_ibvs_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>

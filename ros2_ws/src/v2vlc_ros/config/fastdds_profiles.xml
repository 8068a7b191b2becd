<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS 2.14 (ROS 2 Jazzy, rmw_fastrtps_cpp) profile for the v2vlc runtime graph.

  Why: with the defaults, a participant's shared-memory segment is 512 KiB, smaller than one
  scene PointCloud2 (~870 KB, cut into ~64 KB fragments). Writing the scan recycles the segment's
  buffers, including the small VehicleMeta (pose) written just before it, while a CPU-starved
  reader has not taken that pose yet: the pose is lost and a reliable writer repairs it only after
  its next heartbeat, 3 s by default. Measured: ego and CAV nodes held their scans ~2.8-3.1 s
  waiting for the pose of the same stamp.

  What: (1) a 32 MiB shared-memory segment per participant (several scans in flight fit; the
  memory is reserved lazily in /dev/shm), (2) reliable writers heartbeat every 50 ms (and
  answer NACKs after 2 ms), so whatever is still lost on any transport is repaired within
  ~50 ms instead of 3 s. Everything else stays at the rmw/ROS defaults; the ROS QoS of each
  publisher (history, depth, reliability, durability) still comes from the node code.

  (3) history memory as rmw_fastrtps sets it by itself (PREALLOCATED_WITH_REALLOC), written out
  here because `v2vlc up` runs its graph with RMW_FASTRTPS_USE_QOS_FROM_XML=1, where rmw takes
  the policy from this file: it adds, per run, a reader profile for each CAV's feature topic with
  DYNAMIC memory (rosenv.run_fastdds_profile). Why: a reader's pool grows to its depth times the
  largest sample seen and keeps it; 1 MB messages flooding the ego's 64-deep feature topics left
  the ego node +13 % RSS for good (v2vlc bench hostile). DYNAMIC on every reader also removed that
  but tripled the 5-vehicle soak's end-to-end p99 (the scans), so only the feature topics get it.

  Selected through FASTRTPS_DEFAULT_PROFILES_FILE, which `v2vlc_core.rosenv.ros_env` sets
  (unless already set) for every process it starts. Under a full ROS 2 install:
      export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix v2vlc_ros)/share/v2vlc_ros/config/fastdds_profiles.xml
  With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps appends its own SHM + UDPv4
  transports after these; the SHM transport below is registered first and carries the data.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>v2vlc_shm</transport_id>
        <type>SHM</type>
        <segment_size>33554432</segment_size>
        <port_queue_capacity>1024</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>v2vlc_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="v2vlc_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>v2vlc_shm</transport_id>
          <transport_id>v2vlc_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>

    <data_reader profile_name="v2vlc_reader" is_default_profile="true">
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
    </data_reader>

    <data_writer profile_name="v2vlc_writer" is_default_profile="true">
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
      <times>
        <initialHeartbeatDelay><sec>0</sec><nanosec>5000000</nanosec></initialHeartbeatDelay>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>2000000</nanosec></nackResponseDelay>
      </times>
    </data_writer>
  </profiles>
</dds>

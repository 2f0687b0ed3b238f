rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 11000000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 24
  topics_with_message_count:
    - topic_metadata:
        name: /stereo/left/image_raw/compressed
        type: sensor_msgs/msg/CompressedImage
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a
      message_count: 12
    - topic_metadata:
        name: /stereo/right/image_raw/compressed
        type: sensor_msgs/msg/CompressedImage
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a
      message_count: 12
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - calibration_0.mcap
  files:
    - path: calibration_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1700000000000000000
      duration:
        nanoseconds: 11000000000
      message_count: 24
  custom_data:
    vcs_ibvs.bag: calibration
    vcs_ibvs.rig: stereo_verged.yaml
    vcs_ibvs.board: "9 6 0.08 0.056 DICT_5X5_100"
  ros_distro: jazzy
rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 12584799203
  files:
  - duration:
      nanoseconds: 12584799203
    message_count: 6170
    path: door_approach_lod4.mcap
    starting_time:
      nanoseconds_since_epoch: 1781515800000000000
  message_count: 6170
  relative_file_paths:
  - door_approach_lod4.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1781515800000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 126
    topic_metadata:
      name: /phone/camera/image_raw/compressed
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/CompressedImage
      type_description_hash: 
        RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a
  - message_count: 126
    topic_metadata:
      name: /phone/camera/camera_info
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/CameraInfo
      type_description_hash: 
        RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
  - message_count: 2518
    topic_metadata:
      name: /phone/imu/data_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 630
    topic_metadata:
      name: /phone/imu/mag
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/MagneticField
      type_description_hash: 
        RIHS01_e80f32f56a20486c9923008fc1a1db07bbb273cbbf6a5b3bfa00835ee00e4dff
  - message_count: 126
    topic_metadata:
      name: /ground_truth/camera_pose
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 2518
    topic_metadata:
      name: /ground_truth/imu_pose
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 126
    topic_metadata:
      name: /ground_truth/doors
      offered_qos_profiles: []
      serialization_format: cdr
      type: cityar_msgs/msg/DoorDetections
      type_description_hash: 
        RIHS01_04d31514db6ae7a2e38864f8fbc11621dfc9c2690eec7e56c6b527c107a3db97
  version: 9

rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 36500000000
  files:
  - duration:
      nanoseconds: 36500000000
    message_count: 1100
    path: demo_agv_silent.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 1100
  relative_file_paths:
  - demo_agv_silent.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /bag/meta
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 109
    topic_metadata:
      name: /clock
      offered_qos_profiles: []
      serialization_format: cdr
      type: rosgraph_msgs/msg/Clock
      type_description_hash: 
        RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
  - message_count: 10
    topic_metadata:
      name: /tasks
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/Task
      type_description_hash: 
        RIHS01_5f0524b63fae2b735fd52cfe54ee9ca5ea87d698d146f39e05aeb3bbaec05608
  - message_count: 13
    topic_metadata:
      name: /planner/status
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/PlannerStatus
      type_description_hash: 
        RIHS01_91de1544f236e0b95f066f87550cd6c273599dc0c8266b93565eb9290f414570
  - message_count: 90
    topic_metadata:
      name: /agv/agv01/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv01/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 90
    topic_metadata:
      name: /agv/agv02/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv02/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 90
    topic_metadata:
      name: /agv/agv03/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv03/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 90
    topic_metadata:
      name: /agv/agv04/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv04/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 90
    topic_metadata:
      name: /agv/agv05/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv05/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 90
    topic_metadata:
      name: /agv/agv06/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv06/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 89
    topic_metadata:
      name: /agv/agv07/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv07/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 89
    topic_metadata:
      name: /agv/agv08/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv08/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 89
    topic_metadata:
      name: /agv/agv09/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv09/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  - message_count: 40
    topic_metadata:
      name: /agv/agv10/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/AgvState
      type_description_hash: 
        RIHS01_b539973da7d6971fbfa66ed5301649ecbcb448ee624b95e7340ae9f21c76d4b3
  - message_count: 12
    topic_metadata:
      name: /agv/agv10/route_command
      offered_qos_profiles: []
      serialization_format: cdr
      type: agv_fleet_msgs/msg/RouteCommand
      type_description_hash: 
        RIHS01_41afbb203391a85e79ee2ba5858f2bfd24a15742d6b7b1375453f37920f3a037
  version: 9

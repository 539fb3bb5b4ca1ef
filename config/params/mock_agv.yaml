# Mock AGV parameters, for every mock_agv process (node names differ: mock_agv_<id>).
#   ros2 run agv_fleet_manager mock_agv --ros-args -r __node:=mock_agv_agv01 \
#     --params-file config/params/mock_agv.yaml -p agv_id:=agv01
/**:
  ros__parameters:
    plant_file: paper
    # start_nodes: ['3,4']       # per AGV of agv_ids; default: the plant file's fleet
    publish_rate_hz: 10.0        # AgvState rate on the node clock (plant time with sim time)
    agv_topic_prefix: /agv
    frame_id: map

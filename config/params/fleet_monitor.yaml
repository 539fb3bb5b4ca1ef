fleet_monitor:
  ros__parameters:
    plant_file: paper
    dt_s: 1.0
    duration_s: 0.0              # report and exit this long after the first plan; 0 = on request
    emit_states: false
    agv_topic_prefix: /agv

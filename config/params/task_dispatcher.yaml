task_dispatcher:
  ros__parameters:
    plant_file: paper
    mode: loops                  # loops: the paper's four fixed loops; random: station to station
    seed: 0
    arrival_tolerance_m: 0.3
    agv_topic_prefix: /agv

task_dispatcher:
  ros__parameters:
    plant_file: paper
    mode: loops                  # loops: the paper's four fixed loops; random: station to station
                                 # goals: one task per AGV to its entry of goals (one-shot)
    # goals: ['a0000=12,7']      # mode goals: AGV=GOAL, GOAL a station (or a node with one)
    wait_for_subscribers: 0      # mode goals: send once /tasks has this many readers
    match_timeout_s: 120.0       # ... waiting at most this long (wall s)
    send_rate_hz: 10.0           # mode goals: tasks per wall second at most (0: at once)
    via: topic                   # mode goals: topic (/tasks) or service (answered batches to
    batch: 100                   # /planner/submit_tasks, this many per call)
    seed: 0
    arrival_tolerance_m: 0.3
    agv_topic_prefix: /agv

fleet_monitor:
  ros__parameters:
    plant_file: paper
    dt_s: 1.0
    duration_s: 0.0              # report and exit this long after the first plan; 0 = on request
    emit_states: false
    emit_commands: true          # print every RouteCommand as a JSON line
    watch_commands: true         # false: no command subscriptions (large fleets)
    state_writers: true          # false: publish_state makes its writer when asked
    substeps: 1                  # >1: contact also checked between reports (straight-line)
    stop_at_goals: false         # with goals: final report once every AGV is at its goal
    # goals: ['a0000=12,7']      # one-shot: AGV=GOAL (node or station) per AGV: arrivals
    agv_topic_prefix: /agv

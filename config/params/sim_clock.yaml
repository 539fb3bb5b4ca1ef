# Lockstep simulation clock (only for use_sim_time runs: demo, tests).
sim_clock:
  ros__parameters:
    plant_file: paper
    step_s: 0.5                  # plant time per step, s (half a time step: mid-move poses too)
    sync_period_s: 3.0           # = the planner's period_s: wait for its status at multiples
    wait_timeout_s: 2.0          # longest wait for the AGVs' states of a step, wall s
    plan_wait_timeout_s: 5.0     # longest wait for the planner at a cycle, wall s
    startup_timeout_s: 60.0
    expected_clock_subscribers: 0
    max_real_time_factor: 0.0    # 0 = as fast as the nodes keep up
    start_time_s: 0.0
    end_time_s: 0.0              # 0 = never stop
    sync_commands: false         # true: a cycle also waits until every AGV has its command
    agv_topic_prefix: /agv

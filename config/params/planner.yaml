# Planner node parameters (agv_fleet_manager/ros/config.py: PLANNER_PARAMS has ranges/docs).
#   ros2 run agv_fleet_manager planner --ros-args --params-file config/params/planner.yaml
planner:
  ros__parameters:
    plant_file: paper            # path, or a shipped plant name
    solver: sa                   # any `agv-fleet backends` name, or conventional; changeable live
    backup_solver: greedy        # used when the solver fails or is unavailable ('' none)
    dt_s: 1.0                    # s; cells are speed x dt long (0.5 m on the paper plant)
    period_s: 3.0                # control period T, s
    horizon_s: 5.0               # planning horizon H, s (6 candidates per AGV)
    safety_distance_m: 0.0       # m; 0 = the plant file's (1.5 m)
    priority_rule: false         # the paper's "Gurobi +" rule
    time_limit_s: 1.0            # solver time limit per cycle, s
    deadline_s: 2.0              # wall-clock deadline of a solve, s, then fall back
    seed: 0
    stale_after_s: 2.0           # older AGV states make the AGV a fixed obstacle, s
    off_plant_tolerance_m: 0.5   # farther than this from every lane cell is off the plant, m
    command_validity_s: 0.0      # RouteCommand.valid_for, s; 0 = the horizon
    late_tolerance_s: 0.25       # a plan later than this (s) is dropped; AGVs keep the last one
    state_sync_timeout_s: 0.5    # wait (wall s) for the AGVs' states of the cycle instant
    # agv_ids: [agv01, agv02]    # default (unset): the plant file's fleet section
    require_all_agvs: true       # move nobody until every AGV has reported once
    agv_topic_prefix: /agv
    frame_id: map
    zone_radius_m: 3.5           # intersection zone of the conventional controller, m

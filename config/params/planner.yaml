# Planner node parameters (agv_fleet_manager/control/params.py: PLANNER_PARAMS has ranges/docs).
#   ros2 run agv_fleet_manager planner --ros-args --params-file config/params/planner.yaml
planner:
  ros__parameters:
    plant_file: paper            # path, or a shipped plant name
    solver: sa                   # any `agv-fleet backends` name, NAME+split, or conventional;
                                 # changeable live
    backend_options: ''          # e.g. 'qpu.mock=true' or 'num_reads=128' (NAME.key: NAME only)
    split_workers: 0             # worker processes of a NAME+split solver; 0 = its default
    backup_solver: greedy        # used when the solver fails or is unavailable ('' none)
    dt_s: 1.0                    # s; cells are speed x dt long (0.5 m on the paper plant)
    period_s: 3.0                # control period T, s
    horizon_s: 5.0               # planning horizon H, s (6 candidates per AGV)
    safety_distance_m: 0.0       # m; 0 = the plant file's (1.5 m)
    priority_rule: false         # the paper's "Gurobi +" rule
    merge_zones: true            # one AGV at a time on a merge approach (off for MovingAI grids)
    time_limit_s: 1.0            # solver time limit per cycle, s
    deadline_s: 2.0              # wall-clock deadline of a solve, s, then fall back
    seed: 0
    stale_after_s: 2.0           # older AGV states (and older than 2.5 of its report intervals) make the AGV a fixed obstacle, s
    off_plant_tolerance_m: 0.5   # farther than this from every lane cell is off the plant, m
    command_validity_s: 0.0      # RouteCommand.valid_for, s; 0 = the horizon
    late_tolerance_s: 0.25       # a plan later than this (s) is dropped; AGVs keep the last one
    state_sync_timeout_s: 0.5    # wait (wall s, at most a tenth of period_s unless the clock stands still: lockstep) for the AGVs' states of the cycle instant
    plan_ahead_s: 1.0            # on a running clock, plan for this much after the cycle instant, s; 0 = the instant
    delivery_margin_s: 0.3       # on a running clock, a plan must be out this long before its instant (+ late_tolerance_s): the time commands take to reach and be taken by every AGV, s
    executor_batch_s: -1.0       # executor pause before each wait, s (one pass takes every state that came); < 0 = 20 us per AGV, at most 50 ms
    state_queue_depth: 0         # states kept per AGV until taken; 0 = 5, or 1 above 200 AGVs
    # agv_ids: [agv01, agv02]    # default (unset): the plant file's fleet section
    require_all_agvs: true       # move nobody until every AGV has reported once
    agv_topic_prefix: /agv
    frame_id: map
    zone_radius_m: 3.5           # intersection zone of the conventional controller, m
    # Coordination rules for AGVs on task routes (loop routes are never re-routed):
    detours: true                # detours, move-aside, priorities, standoffs, maneuvers
    stuck_steps: 2               # steps without moving before a way round is offered
    move_aside: true             # a parked AGV may step aside for another
    priority_by: age             # age (since it last reached a goal) or wait (since it moved)
    wait_gain: 0.05              # priority per step of age or wait
    maneuver_after_steps: 120    # no nearer its goal this long: a joint maneuver; 0 = never
    maneuver_radius: 6           # a maneuver's region, cells around the ways home
    maneuver_max_agents: 24      # AGVs in one maneuver at most

# Outcome of one planning cycle.

std_msgs/Header header        # stamp = end of the cycle
uint64 cycle                  # cycle counter
string backend                # solver / planner backend used
float64 solve_time_s          # wall time of the solve, s
float64 objective             # objective value of the plan (backend's units)
bool feasible
string fallback               # fallback used (empty when none)
float64 working_rate          # fraction of AGVs doing useful work, 0..1
uint32 agv_count              # AGVs in the plan
string[] stale_agvs           # AGVs whose state was too old to plan with
string message                # human-readable detail

# What the plan was computed from, so that a recorded bag replays exactly: the cycle instant,
# and per AGV of the planner's agv_ids what it had heard when the snapshot was built.
float64 cycle_instant_s         # the instant the plan is for (its step 0), s; 0 in cycle 0
string[] input_agvs
float64[] input_state_stamps_s  # stamp of the newest state heard from it, s; -1: none yet
string[] input_task_ids         # the task it was planned with; '' = none

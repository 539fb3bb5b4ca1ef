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

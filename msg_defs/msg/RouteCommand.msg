# Timed route for one AGV, from one planning cycle.

std_msgs/Header header        # stamp = time the plan was made; frame_id = map frame
string agv_id
uint64 plan_id                # increases with each plan; AGVs ignore older ones
TimedWaypoint[] waypoints     # in time order
builtin_interfaces/Duration valid_for  # plan expires at header.stamp + valid_for
bool hold                     # true: stop and hold at the current position (waypoints may be empty)

# A transport task: visit the stations in order.

std_msgs/Header header        # stamp = time the task was issued
string task_id
string agv_id                 # AGV to use (empty: the planner assigns one)
string[] stations             # station names, in visiting order
bool loop                     # true: start again at stations[0] after the last one
string route                  # name of a predefined route (empty when stations are given)

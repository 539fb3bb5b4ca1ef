# One change of a task's state: the answer to a submission, or a transition of its lifecycle
# (accepted -> assigned -> active -> done; failed or cancelled from any unfinished state; an
# assigned or active transport order may go back to accepted when its AGV is lost).

std_msgs/Header header        # stamp = when the state changed (planner's clock)
string task_id
string state                  # accepted, rejected, assigned, active, done, failed, cancelled
string agv_id                 # AGV holding the task ('' when none)
string reason                 # why: rejected, failed, cancelled, requeued, duplicate ('' otherwise)
# The task as accepted (empty in a 'rejected' answer): a station-to-station order (two or
# more stations, loop false) is picked up at its first station and dropped at its last.
string[] stations
bool loop
string route

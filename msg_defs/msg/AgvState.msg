# State of one AGV as reported by the vehicle (or its adapter).

uint8 STATUS_IDLE=0
uint8 STATUS_MOVING=1
uint8 STATUS_HOLDING=2
uint8 STATUS_ERROR=3
uint8 STATUS_WORKING=4        # at a station, executing a station action (pick, drop): it
                              # stands there until it reports another status

std_msgs/Header header        # stamp = time of the measurement; frame_id = map frame
string agv_id
geometry_msgs/Pose pose       # position in m, orientation as a unit quaternion, map frame
string edge_from              # graph node the AGV left (empty when on a node)
string edge_to                # graph node the AGV is heading to (empty when on a node)
float64 edge_offset_m         # distance travelled along edge_from -> edge_to, m
uint32 cell                   # grid cell index the AGV occupies
float64 speed_mps             # m/s, >= 0
uint8 status                  # one of STATUS_*
string task_id                # current task (empty when none)

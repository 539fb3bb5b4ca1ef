# A point of a timed route: be at position (in cell) at time stamp.

builtin_interfaces/Time stamp # absolute time to reach the waypoint
geometry_msgs/Point position  # m, map frame
uint32 cell                   # grid cell index of position

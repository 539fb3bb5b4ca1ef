# Loops that visit stations at the ends of dead-end spurs, entered and left by the same lane:
# a test plant for blocks (core/blocks.py, control/blocks.py).
#
#              s2 (10,18)
#               |  spur, 8 m, two-way
#   n5 (0,10) <- n4 (10,10) <------- n3 (20,10)
#      |          ^                    ^
#      v          |  one-way north     |
#   n0 (0,0)  -> n1 (10,0)  -------> n2 (20,0)
#               |  spur, 8 m, two-way
#              s1 (10,-8)
#
# Both loops run counter-clockwise. The west loop (n0 n1 s1 n1 n4 n5) and the outer loop
# (n0 n1 s1 n1 n2 n3 n4 s2 n4 n5) both drive down to dock1 at s1 and back up the same lane; the
# outer loop also serves dock2 at s2. An AGV that follows another into a spur stands between
# the first one and the way out. Other lanes are one-way, 10 m. 2 + 3 AGVs.
name: station_spur
description: Two loops serving stations at the ends of 8 m dead-end spurs
# safety_distance_m: between AGV centres in the plane; bodies agv_length_m x agv_width_m
params: {speed_mps: 0.5, safety_distance_m: 1.5, agv_length_m: 1.0, agv_width_m: 0.6}
nodes:
  - {id: n0, x: 0, y: 0}
  - {id: n1, x: 10, y: 0}
  - {id: n2, x: 20, y: 0}
  - {id: n3, x: 20, y: 10}
  - {id: n4, x: 10, y: 10}
  - {id: n5, x: 0, y: 10}
  - {id: s1, x: 10, y: -8}
  - {id: s2, x: 10, y: 18}
lanes:
  - {from: n0, to: n1}
  - {from: n1, to: n2}
  - {from: n2, to: n3}
  - {from: n3, to: n4}
  - {from: n4, to: n5}
  - {from: n5, to: n0}
  - {from: n1, to: n4}
  - {from: n1, to: s1, two_way: true}
  - {from: n4, to: s2, two_way: true}
stations:
  - {id: dock1, node: s1}
  - {id: dock2, node: s2}
  - {id: home, node: n0}
routes:
  - {id: west, nodes: [n0, n1, s1, n1, n4, n5]}
  - {id: outer, nodes: [n0, n1, s1, n1, n2, n3, n4, s2, n4, n5]}
fleet:
  - {id: agv1, route: west, start: n0}
  - {id: agv2, route: west, start: n4}
  - {id: agv3, route: outer, start: n2}
  - {id: agv4, route: outer, start: n3}
  - {id: agv5, route: outer, start: n5}

# Two loops that share one two-way, single-lane aisle and drive it in opposite directions: a
# test plant for blocks (core/blocks.py, control/blocks.py).
#
#   w1 (0,10) <-------- b (10,10) <-------- e1 (20,10)
#      |                  ^ |                  ^
#      v                  | v  aisle a <-> b   |
#   w0 (0,0)  --------> a (10,0)  --------> e0 (20,0)
#
# Both loops run counter-clockwise. The west loop climbs the aisle a -> b, the east loop comes
# down it b -> a: an AGV of each meets the other head-on on its one lane (10 m, 19 cells of
# 0.5 m), where neither can pass, unless one waits outside until the other has left. All other
# lanes are one-way, 10 m. 3 AGVs per loop.
name: two_way_aisle
description: Two counter-clockwise loops sharing a 10 m two-way single-lane aisle
# safety_distance_m: between AGV centres in the plane; bodies agv_length_m x agv_width_m
params: {speed_mps: 0.5, safety_distance_m: 1.5, agv_length_m: 1.0, agv_width_m: 0.6}
nodes:
  - {id: w0, x: 0, y: 0}
  - {id: a, x: 10, y: 0}
  - {id: e0, x: 20, y: 0}
  - {id: w1, x: 0, y: 10}
  - {id: b, x: 10, y: 10}
  - {id: e1, x: 20, y: 10}
lanes:
  - {from: w0, to: a}
  - {from: a, to: b, two_way: true}
  - {from: b, to: w1}
  - {from: w1, to: w0}
  - {from: a, to: e0}
  - {from: e0, to: e1}
  - {from: e1, to: b}
stations:
  - {id: west_dock, node: w0}
  - {id: east_dock, node: e1}
routes:
  - {id: west, nodes: [w0, a, b, w1]}
  - {id: east, nodes: [a, e0, e1, b]}
fleet:
  - {id: agv1, route: west, start: w0}
  - {id: agv2, route: west, start: b}
  - {id: agv3, route: west, start: w1}
  - {id: agv4, route: east, start: a}
  - {id: agv5, route: east, start: e0}
  - {id: agv6, route: east, start: e1}

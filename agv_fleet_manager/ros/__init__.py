"""ROS 2 layer: rclpy nodes over the pure core (DESIGN.md §4).

Nodes (console scripts): ``planner``, ``mock_agv``, ``task_dispatcher``, ``sim_clock``,
``fleet_monitor``; ``agv-fleet-demo`` starts them all as separate processes.

Only the ``*_node`` modules, :mod:`.qos`, :mod:`.convert` and :mod:`._node` import rclpy or
message packages. The node logic lives in plain classes, unit-tested without DDS:
:mod:`.mock_vehicle` (mock AGV motion), :mod:`.lockstep` (the lockstep clock),
:mod:`.task_feeds` (the dispatcher's tasks), :mod:`.fleet_observer` (the independent safety
monitor) and :mod:`.config` (every node's parameters).

Command protocol: a RouteCommand says "be at waypoint k's cell at its stamp"; an AGV follows
its newest valid command and stops where it is when the command expires
(``header.stamp + valid_for``) or when it refuses one. The planner relies on this to predict
an AGV whose state is late.

Topics and QoS (``<id>`` is an AGV id; ``/agv`` is the ``agv_topic_prefix`` parameter):

========================== ============================ ========================================
topic                      type                         QoS (why)
========================== ============================ ========================================
/agv/<id>/state            agv_fleet_msgs/AgvState      writer (mock AGV): reliable,
                                                        transient-local, keep-last 5, so both
                                                        kinds of reader match.
                                                        planner: best-effort, volatile,
                                                        keep-last 5 (a late pose is worthless;
                                                        depth 5 so a bad sample is still seen;
                                                        matches best-effort AGV adapters too).
                                                        sim_clock, fleet_monitor: reliable,
                                                        transient-local, keep-last 10 (every
                                                        sample; the latest one on joining)
/agv/<id>/route_command    agv_fleet_msgs/RouteCommand  reliable, volatile, keep-last 2 (a lost
                                                        plan stops an AGV; an old one is
                                                        useless: it carries valid_for)
/tasks                     agv_fleet_msgs/Task          reliable, transient-local, keep-all
                                                        (no task is lost however many come at
                                                        once; a late or restarted planner gets
                                                        every task sent; each is answered)
/tasks/status              agv_fleet_msgs/TaskStatus    reliable, volatile, keep-all (every
                                                        answer and transition is delivered)
/planner/status            agv_fleet_msgs/PlannerStatus reliable, transient-local, keep-last 10
                                                        (late joiners see the latest)
/diagnostics               diagnostic_msgs/             reliable, volatile, keep-last 10
                           DiagnosticArray              (what diagnostic_aggregator expects)
/clock                     rosgraph_msgs/Clock          best-effort, volatile, keep-last 1
                                                        (ROS convention: rclcpp ClockQoS,
                                                        rclpy TimeSource); sim_clock re-sends
                                                        the same instant while it waits
========================== ============================ ========================================
"""

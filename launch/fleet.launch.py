"""Planner, one mock AGV per fleet entry and the task dispatcher (and, with sim_time:=true,
the lockstep clock), as on a ROS install:

    ros2 launch agv_fleet_manager fleet.launch.py solver:=sa
    ros2 launch agv_fleet_manager fleet.launch.py sim_time:=true      # faster than real time
    ros2 launch agv_fleet_manager fleet.launch.py mock_agvs:=false    # real AGVs / adapters

Here (PyPI wheels, no `launch` package) `agv-fleet-demo` starts the same nodes itself.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "agv_fleet_manager"


def _nodes(context):
    share = get_package_share_directory(PACKAGE)
    params = os.path.join(share, "config", "params")
    plant = LaunchConfiguration("plant").perform(context)
    solver = LaunchConfiguration("solver").perform(context)
    sim_time = LaunchConfiguration("sim_time").perform(context).lower() == "true"
    mocks = LaunchConfiguration("mock_agvs").perform(context).lower() == "true"
    common = {"use_sim_time": sim_time, "plant_file": plant}

    from agv_fleet_manager.core.plant import load_plant
    from agv_fleet_manager.ros.config import resolve_plant_file

    fleet = [f.agv_id for f in load_plant(resolve_plant_file(plant)).fleet]
    nodes = [
        Node(package=PACKAGE, executable="planner", name="planner", output="screen",
             parameters=[os.path.join(params, "planner.yaml"), common, {"solver": solver}]),
        Node(package=PACKAGE, executable="task_dispatcher", name="task_dispatcher",
             output="screen",
             parameters=[os.path.join(params, "task_dispatcher.yaml"), common]),
    ]
    if mocks:
        nodes += [
            Node(package=PACKAGE, executable="mock_agv", name=f"mock_agv_{a}", output="log",
                 parameters=[os.path.join(params, "mock_agv.yaml"), common, {"agv_id": a}])
            for a in fleet
        ]
    if sim_time:
        nodes.append(Node(package=PACKAGE, executable="sim_clock", name="sim_clock",
                          output="screen",
                          parameters=[os.path.join(params, "sim_clock.yaml"),
                                      {"plant_file": plant,
                                       "expected_clock_subscribers":
                                       2 + (len(fleet) if mocks else 0)}]))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("plant", default_value="paper",
                              description="plant file or shipped plant name"),
        DeclareLaunchArgument("solver", default_value="sa",
                              description="solver backend, or conventional"),
        DeclareLaunchArgument("sim_time", default_value="false",
                              description="run on /clock from the lockstep sim_clock"),
        DeclareLaunchArgument("mock_agvs", default_value="true",
                              description="start one mock_agv per AGV of the plant's fleet"),
        OpaqueFunction(function=_nodes),
    ])

"""ament_python package agv_fleet_manager (installs like any ROS 2 Python package)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "agv_fleet_manager"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config/plants", glob("config/plants/*.yaml")),
        ("share/" + package_name + "/config/params", glob("config/params/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
    ],
    package_data={package_name: ["data/*.yaml"],
                  package_name + ".vda5050": ["schemas/SOURCE.md", "schemas/*/*.schema",
                                              "schemas/*/LICENSE.txt"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="agv_fleet_manager developers",
    maintainer_email="agv-fleet-manager@example.org",
    description="Collision-free AGV fleet control by QUBO/ILP route selection "
    "(Ohzeki et al. 2019) as a ROS 2 package",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "agv-fleet = agv_fleet_manager.cli:main",
            "agv-fleet-demo = agv_fleet_manager.ros.demo:main",
            # ROS 2 executables (`ros2 run agv_fleet_manager <name>`; setup.cfg installs them
            # in lib/agv_fleet_manager)
            "planner = agv_fleet_manager.ros.planner_node:main",
            "mock_agv = agv_fleet_manager.ros.mock_agv_node:main",
            "task_dispatcher = agv_fleet_manager.ros.task_dispatcher_node:main",
            "sim_clock = agv_fleet_manager.ros.sim_clock_node:main",
            "fleet_monitor = agv_fleet_manager.ros.monitor_node:main",
            "bag_recorder = agv_fleet_manager.ros.recorder_node:main",
            "replay_driver = agv_fleet_manager.ros.replay_driver_node:main",
            "vda5050_bridge = agv_fleet_manager.ros.vda5050_bridge_node:main",
            "agv_emulator = agv_fleet_manager.ros.agv_emulator_node:main",
            "task_client = agv_fleet_manager.ros.task_client_node:main",
        ],
    },
)

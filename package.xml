<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agv_fleet_manager</name>
  <version>0.1.0</version>
  <description>Collision-free AGV fleet control by QUBO/ILP route selection (Ohzeki et al. 2019)</description>
  <maintainer email="agv-fleet-manager@example.org">agv_fleet_manager developers</maintainer>
  <license>Apache-2.0</license>

  <!-- core (plant model, problem, solvers, simulator) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-networkx</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-paho-mqtt</exec_depend>
  <exec_depend>python3-jsonschema</exec_depend>

  <!-- ROS 2 nodes (agv_fleet_manager/ros) and launch files -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>agv_fleet_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>mosquitto</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

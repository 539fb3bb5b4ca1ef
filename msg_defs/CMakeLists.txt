cmake_minimum_required(VERSION 3.8)
project(agv_fleet_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AgvState.msg"
  "msg/Task.msg"
  "msg/TimedWaypoint.msg"
  "msg/RouteCommand.msg"
  "msg/PlannerStatus.msg"
  "msg/TaskStatus.msg"
  "srv/SubmitTasks.srv"
  "srv/CancelTask.srv"
  DEPENDENCIES builtin_interfaces geometry_msgs std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

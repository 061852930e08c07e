cmake_minimum_required(VERSION 3.8)
project(nfodd_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ControlEnabled.msg"
  "msg/FilterWeights.msg"
  "msg/GuardEvent.msg"
  "msg/Setpoint.msg"
  "msg/Status.msg"
  "srv/SetFlyingHeight.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nfodd_ros</name>
  <version>0.1.0</version>
  <description>The rclpy glue every nfodd node shares (the one nfodd room that imports rclpy besides the nodes): the per-sample node skeleton (SampleNode), QoS profiles, parameter declaration from nfodd_common.params metadata, subscriber gate and stall watch, 1 Hz diagnostics, the composed process's intra-process bus and the standard main() runner. No physics, no algorithms.</description>
  <maintainer email="maintainers@nfodd-project.org">nfodd maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>nfodd_common</exec_depend>
  <exec_depend>nfodd_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>


  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_xmllint</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

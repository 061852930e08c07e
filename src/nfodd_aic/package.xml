<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nfodd_aic</name>
  <version>0.1.0</version>
  <description>Adaptive inverse control of the nfodd pickup-head flying height: NLMS/LMS FIR filters (eq. 40-41), training signals, adaptive modeler and filtered-x inverse controller; nodes adaptive_modeler and inverse_controller. Core modules are pure Python (numpy/scipy), no ROS imports.</description>
  <maintainer email="maintainers@nfodd-project.org">nfodd maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>nfodd_common</exec_depend>
  <exec_depend>nfodd_ros</exec_depend>
  <exec_depend>nfodd_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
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

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nfodd_sensors</name>
  <version>0.1.0</version>
  <description>Instrument models of the nfodd rig: dual laser Doppler vibrometer (beam 1 on the slider, beam 2 on the disk) with decoder bandwidth, noise floor, velocity and displacement range, speckle dropout and a 10 kHz A/D card; node ldv_sensors. The core (ldv.py) is pure Python (numpy/scipy), no ROS imports.</description>
  <maintainer email="maintainers@nfodd-project.org">nfodd maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>nfodd_common</exec_depend>
  <exec_depend>nfodd_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <exec_depend>python3-scipy</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_xmllint</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

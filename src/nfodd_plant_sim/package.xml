<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nfodd_plant_sim</name>
  <version>0.1.0</version>
  <description>Physics of the near-field optical disk drive rig: pickup head G_p (eq. 1/2) with compensator C_p (eq. 3), PZT bender hysteresis (Prandtl-Ishlinskii), disk runout with spin-up and spindle index, nonlinear air bearing. The core modules are pure Python (numpy/scipy); the node plant_sim wraps them.</description>
  <maintainer email="maintainers@nfodd-project.org">nfodd maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- python-control: the head loop's offline margins (head_analysis.py); the key installs
       it with pip -->
  <exec_depend>python-control-pip</exec_depend>
  <exec_depend>nfodd_common</exec_depend>
  <exec_depend>nfodd_ros</exec_depend>
  <exec_depend>nfodd_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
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

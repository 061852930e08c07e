<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nfodd_common</name>
  <version>0.1.0</version>
  <description>Shared constants (sample rate, spindle speed, filter sizes), topic names with units and declarative parameter metadata for the nfodd packages. Pure Python, no ROS imports (the nodes' rclpy glue lives in nfodd_ros); also the one CDR codec of the Float64/UInt64 messages (cdr.py).</description>
  <maintainer email="maintainers@nfodd-project.org">nfodd maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <!-- the compiled per-sample kernels (kernels.py) -->
  <exec_depend>python3-numba</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_xmllint</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

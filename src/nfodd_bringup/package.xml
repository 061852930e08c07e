<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nfodd_bringup</name>
  <version>0.1.0</version>
  <description>Command-line tool, paper scenarios (YAML), in-process runner, graph launcher and launch file, MCAP recorder and bag analysis for the nfodd adaptive inverse control graph.</description>
  <maintainer email="maintainers@nfodd-project.org">nfodd maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>nfodd_common</exec_depend>
  <exec_depend>nfodd_ros</exec_depend>
  <exec_depend>nfodd_interfaces</exec_depend>
  <exec_depend>nfodd_plant_sim</exec_depend>
  <exec_depend>nfodd_sensors</exec_depend>
  <exec_depend>nfodd_aic</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pandas</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosbags: the bag reader the tests check against; rosdep installs it with pip -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- the mcap library: rosdep has no key of its own for it; mcap-ros2-support (pip)
       depends on it and brings it -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- No rosdep key exists for dask/distributed (sweeps), pyarrow (runs.parquet), zstandard
       and lz4 (MCAP chunk compression): scripts/setup.sh installs them into its venv with pip
       (requirements/python.txt pins them). -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_xmllint</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>voxpose</name>
  <version>0.1.0</version>
  <description>Live markerless motion capture: shape from silhouette, 3D shape contexts, MPPCA
    features and MVRVM pose regression (Sun et al., BMVC 2006), as a ROS 2 node suite.</description>
  <maintainer email="voxpose@example.org">voxpose maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rmw_fastrtps_cpp</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <depend>diagnostic_msgs</depend>
  <exec_depend>voxpose_msgs</exec_depend>  <!-- msgs_schema/, built by colcon first -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Not in rosdep: pip install mcap mcap-ros2-support (and rosbags for the tests). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bhm_nodes</name>
  <version>0.1.0</version>
  <description>
    Onboard battery health management for drones: state-of-charge estimation (Coulomb counting,
    EKF, UKF) on equivalent-circuit battery models and end-of-discharge prediction, as ROS 2
    nodes.
  </description>
  <maintainer email="bhm-nodes@users.noreply.github.com">bhm_nodes developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages (Jazzy). -->
  <depend>rclpy</depend>
  <depend>rcl_interfaces</depend>
  <depend>sensor_msgs</depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>diagnostic_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>bhm_msgs</depend>
  <!-- The C extension bhm_nodes.ros._sample_loop compiles against these. -->
  <depend>rcl</depend>
  <depend>rmw</depend>
  <depend>rcutils</depend>
  <depend>rosidl_runtime_c</depend>
  <!-- Python packages: keys of rosdep's own python.yaml. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- Python packages without a key there (numba has none for Ubuntu noble): pip keys of this
       package's own rosdep source, rosdep/bhm_nodes.yaml (README, "Building in a ROS workspace"). -->
  <exec_depend>python3-numba-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-pymavlink-pip</exec_depend>
  <exec_depend>python3-pyulog-pip</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>halfcar_optimizer</name>
  <version>0.1.0</version>
  <description>ROS 2 optimiser node: runs the DOE and response-surface optimisation as a service and publishes recommended coefficients.</description>
  <maintainer email="dev@halfcar.invalid">halfcar developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>halfcar</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

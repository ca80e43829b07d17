<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>controller_node</name>
  <version>0.1.0</version>
  <description>The consensus fault-tolerant controller with prediction of ftc-mas as a ROS 2 node (eqs. 13-14, 35-36, 41).</description>
  <maintainer email="maintainers@ftc-mas.org">ftc-mas maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>ftc_msgs</depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>

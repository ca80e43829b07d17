<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ftc_launcher</name>
  <version>0.1.0</version>
  <description>The ftc command: sim, bench, launch, plot, report, export</description>
  <maintainer email="maintainers@ftc-mas.org">ftc-mas maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>ftc_msgs</depend>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>

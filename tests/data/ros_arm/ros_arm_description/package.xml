<?xml version="1.0"?>
<package format="2">
  <name>ros_arm_description</name>
  <version>0.1.0</version>
  <description>ROS-style description of spray-stack's test arm (our own, for the tests).</description>
  <maintainer email="dev@example.invalid">spray-stack</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>catkin</buildtool_depend>
</package>

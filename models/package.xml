<?xml version="1.0"?>
<!-- Lets Drake resolve package://bimanual/... to this folder (models/). -->
<package format="3">
  <name>bimanual</name>
  <version>0.1.0</version>
  <description>
    Robot and workcell models of the bimanual project: the Franka Emika Panda arm with
    the Franka Hand (URDF), the table, the obstacle (SDFormat) and the two-arm workcell
    (Drake model directives).
  </description>
  <maintainer email="bimanual@example.com">bimanual maintainers</maintainer>
  <license>BSD-3-Clause</license>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

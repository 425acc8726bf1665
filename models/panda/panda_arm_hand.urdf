<?xml version="1.0"?>
<!--
  Franka Emika Panda (FER) arm with the Franka Hand, for Drake.

  Sources:
  - Franka Emika, "Robot and interface specifications" (Panda control parameters):
    joint position, velocity, acceleration and torque limits.
  - franka_ros panda_description (Apache-2.0): joint origins, the flange (link8),
    hand and finger frames, and the collision spheres.
  - C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano, A. De Luca, "Dynamic
    Identification of the Franka Emika Panda Robot With Retrieval of Feasible Parameters
    Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019: link inertials (about the
    COM, in the link frame).
  - Drake's own Panda model: gear ratio and rotor inertias, the excluded collision pairs.

  Every number agrees with bimanual/core/panda.py (tests/test_models.py checks it).
  Visuals are simple primitives, collisions are spheres only. Both fingers are actuated
  separately (no mimic joint). Drake extensions used: drake:acceleration on <limit>,
  drake:rotor_inertia and drake:gear_ratio in <transmission><actuator>, and
  drake:collision_filter_group.
-->
<robot name="panda" xmlns:drake="http://drake.mit.edu">
  <material name="panda_white">
    <color rgba="0.95 0.95 0.95 1"/>
  </material>
  <material name="panda_dark_grey">
    <color rgba="0.25 0.25 0.25 1"/>
  </material>

  <!-- Links: inertials about the COM in the link frame (Gaz et al. 2019). -->
  <link name="panda_link0">
    <inertial>
      <origin xyz="-0.041018 -0.00014 0.049974"/>
      <mass value="0.629769"/>
      <inertia ixx="0.00315" iyy="0.00388" izz="0.004285" ixy="8.29e-07" ixz="0.00015" iyz="8.23e-06"/>
    </inertial>
    <visual>
      <origin xyz="-0.05 0 0.045"/>
      <geometry><box size="0.22 0.16 0.09"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.07"/>
      <geometry><cylinder length="0.14" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="-0.155 0 0.045"/>
      <geometry><box size="0.03 0.1 0.05"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.02 0 0.04"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.01 0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.01 -0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.03 0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.03 -0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.06 0 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.06 0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.06 -0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.09 0 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.09 0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.09 -0.05 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.12 0 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.083"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.113"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="panda_link1">
    <inertial>
      <origin xyz="0.003875 0.002081 -0.04762"/>
      <mass value="4.970684"/>
      <inertia ixx="0.70337" iyy="0.70661" izz="0.009117" ixy="-0.000139" ixz="0.006772" iyz="0.019169"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1015"/>
      <geometry><cylinder length="0.183" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.183"/>
      <geometry><cylinder length="0.02" radius="0.062"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.12" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.13"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.16"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.19"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.04 -0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.075 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.035 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="panda_link2">
    <inertial>
      <origin xyz="-0.003141 -0.02872 0.003495"/>
      <mass value="0.646926"/>
      <inertia ixx="0.007962" iyy="0.02811" izz="0.025995" ixy="-0.003925" ixz="0.010254" iyz="0.000704"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.055"/>
      <geometry><cylinder length="0.11" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <geometry><cylinder length="0.02" radius="0.062"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.1 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.2" radius="0.055"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.035"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.075"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.171 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.136 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.07 0.04"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="panda_link3">
    <inertial>
      <origin xyz="0.027518 0.039252 -0.066502"/>
      <mass value="3.228604"/>
      <inertia ixx="0.037242" iyy="0.036155" izz="0.01083" ixy="-0.004761" ixz="-0.011396" iyz="-0.012805"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.075"/>
      <geometry><cylinder length="0.15" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.155"/>
      <geometry><cylinder length="0.02" radius="0.062"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0.04 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder length="0.08" radius="0.055"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0.0825 0.05 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.1" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.11"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.07"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.0825 0.03 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.0825 0.06 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.04 0.03 -0.03"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="panda_link4">
    <inertial>
      <origin xyz="-0.05317 0.104419 0.027454"/>
      <mass value="3.587895"/>
      <inertia ixx="0.025853" iyy="0.019552" izz="0.028323" ixy="0.007796" ixz="-0.001332" iyz="0.008641"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder length="0.1" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <geometry><cylinder length="0.02" radius="0.062"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.04 0.03 0.02" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder length="0.09" radius="0.05"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="-0.0825 0.065 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.11" radius="0.055"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.03"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.035 0.03 0.04"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.05 0.04 0.01"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0825 0.064 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0825 0.104 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="panda_link5">
    <inertial>
      <origin xyz="-0.011953 0.041065 -0.038437"/>
      <mass value="1.225946"/>
      <inertia ixx="0.035549" iyy="0.029474" izz="0.008627" ixy="-0.002117" ixz="-0.004037" iyz="0.000229"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.205"/>
      <geometry><cylinder length="0.11" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.255"/>
      <geometry><cylinder length="0.02" radius="0.062"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.04 -0.18"/>
      <geometry><box size="0.07 0.08 0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.08 -0.1"/>
      <geometry><cylinder length="0.16" radius="0.035"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.065 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.09" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.24"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.21"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.09 -0.055"/>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.085 -0.08"/>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.085 -0.11"/>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.08 -0.13"/>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.08 -0.15"/>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.07 -0.16"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.08 -0.02"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.08 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.05 -0.2"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.07 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="panda_link6">
    <inertial>
      <origin xyz="0.060149 -0.014117 -0.010517"/>
      <mass value="1.666555"/>
      <inertia ixx="0.001964" iyy="0.004354" izz="0.005433" ixy="0.000109" ixz="-0.001158" iyz="0.000341"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.01"/>
      <geometry><cylinder length="0.06" radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.02"/>
      <geometry><cylinder length="0.02" radius="0.062"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0.045 0.01 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder length="0.09" radius="0.05"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0.088 0.025 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.05" radius="0.055"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0.08 0.03 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.04 0.01 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.04 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.01"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.03"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <link name="panda_link7">
    <inertial>
      <origin xyz="0.010517 -0.004252 0.061597"/>
      <mass value="0.735522"/>
      <inertia ixx="0.012516" iyy="0.010027" izz="0.004815" ixy="-0.000428" ixz="-0.001196" iyz="-0.000741"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04"/>
      <geometry><cylinder length="0.08" radius="0.055"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <geometry><cylinder length="0.02" radius="0.062"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.095"/>
      <geometry><cylinder length="0.024" radius="0.045"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.01"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <link name="panda_link8">
    <visual>
      <origin xyz="0.042 0.042 -0.02" rpy="0 0 0.7853981633974483"/>
      <geometry><box size="0.07 0.04 0.05"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0.042 0.042 -0.02"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
  </link>
  <link name="panda_hand">
    <inertial>
      <origin xyz="-0.01 0 0.03"/>
      <mass value="0.73"/>
      <inertia ixx="0.001" iyy="0.0025" izz="0.0017" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.025"/>
      <geometry><box size="0.055 0.2 0.05"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.055"/>
      <geometry><box size="0.05 0.18 0.01"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.004"/>
      <geometry><cylinder length="0.008" radius="0.04"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.06 0.015"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.06 0.03"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.03"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.06 0.03"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <link name="panda_hand_tcp">
  </link>
  <link name="panda_leftfinger">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="2.375e-06" iyy="2.375e-06" izz="7.5e-07" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0.012 0.028"/>
      <geometry><box size="0.02 0.02 0.052"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.007 0.045"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.015 0.03"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
  </link>
  <link name="panda_rightfinger">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="2.375e-06" iyy="2.375e-06" izz="7.5e-07" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.012 0.028"/>
      <geometry><box size="0.02 0.02 0.052"/></geometry>
      <material name="panda_dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.007 0.045"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.015 0.03"/>
      <geometry><sphere radius="0.012"/></geometry>
    </collision>
  </link>

  <!-- Arm joints: modified-DH chain, all axes z. Limits: Franka specifications. -->
  <joint name="panda_joint1" type="revolute">
    <origin xyz="0 0 0.333"/>
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87" drake:acceleration="15"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <origin rpy="-1.5707963267948966 0 0"/>
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87" drake:acceleration="7.5"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87" drake:acceleration="10"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87" drake:acceleration="12.5"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12" drake:acceleration="15"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <origin rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12" drake:acceleration="20"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12" drake:acceleration="20"/>
  </joint>

  <!-- Flange, hand and hand TCP (fixed). -->
  <joint name="panda_joint8" type="fixed">
    <origin xyz="0 0 0.107"/>
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
  </joint>
  <joint name="panda_hand_joint" type="fixed">
    <origin rpy="0 0 -0.7853981633974483"/>
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
  </joint>
  <joint name="panda_hand_tcp_joint" type="fixed">
    <origin xyz="0 0 0.1034"/>
    <parent link="panda_hand"/>
    <child link="panda_hand_tcp"/>
  </joint>

  <!-- Fingers: two independent prismatic joints, 0 (closed) .. 0.04 m each. -->
  <joint name="panda_finger_joint1" type="prismatic">
    <origin xyz="0 0 0.0584"/>
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="70"/>
  </joint>
  <joint name="panda_finger_joint2" type="prismatic">
    <origin xyz="0 0 0.0584"/>
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="70"/>
  </joint>

  <!-- Actuators, in this order: joint1..joint7, finger1, finger2. Rotor inertia
       [kg m^2] and gear ratio give Drake's reflected inertia. -->
  <transmission name="panda_joint1_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint1">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_motor1">
      <drake:rotor_inertia value="6.057e-05"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_joint2_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint2">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_motor2">
      <drake:rotor_inertia value="6.057e-05"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_joint3_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint3">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_motor3">
      <drake:rotor_inertia value="6.057e-05"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_joint4_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint4">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_motor4">
      <drake:rotor_inertia value="6.057e-05"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_joint5_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint5">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_motor5">
      <drake:rotor_inertia value="4.625e-05"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_joint6_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint6">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_motor6">
      <drake:rotor_inertia value="4.625e-05"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_joint7_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint7">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_motor7">
      <drake:rotor_inertia value="2.055e-05"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_finger_joint1_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_finger_joint1">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_finger_motor1"/>
  </transmission>
  <transmission name="panda_finger_joint2_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_finger_joint2">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="panda_finger_motor2"/>
  </transmission>

  <!-- Collision filters. Drake itself ignores bodies joined by a joint and bodies
       welded together (link7, link8, hand, TCP). Also ignored: link5-link7 and
       link6-link8 (as in Drake's own Panda model; the link8 sphere grazes the
       link6 wrist housing), and every pair within the gripper, fingers included.
       No other pair of one arm overlaps in more than a few percent of random
       joint configurations, so all other self-collisions stay checked. -->
  <drake:collision_filter_group name="link5_link7">
    <drake:member link="panda_link5"/>
    <drake:member link="panda_link7"/>
    <drake:ignored_collision_filter_group name="link5_link7"/>
  </drake:collision_filter_group>
  <drake:collision_filter_group name="link6_link8">
    <drake:member link="panda_link6"/>
    <drake:member link="panda_link8"/>
    <drake:ignored_collision_filter_group name="link6_link8"/>
  </drake:collision_filter_group>
  <drake:collision_filter_group name="gripper">
    <drake:member link="panda_link7"/>
    <drake:member link="panda_link8"/>
    <drake:member link="panda_hand"/>
    <drake:member link="panda_leftfinger"/>
    <drake:member link="panda_rightfinger"/>
    <drake:ignored_collision_filter_group name="gripper"/>
  </drake:collision_filter_group>
</robot>

# Two-arm workcell: table, obstacle and two Franka Panda arms.
#
# World frame: z = 0 on the table top, x forward (away from the robots), origin midway
# between the two robot bases. Both arms face +x. The board is not part of this file;
# the station adds it from the scenario parameters.
#
# default_joint_positions is Q_READY of bimanual/core/panda.py (fingers 0.04 m open).
directives:
- add_model:
    name: table
    file: package://bimanual/table.sdf
- add_weld:
    parent: world
    child: table::table_top

- add_model:
    name: obstacle
    file: package://bimanual/obstacle.sdf
- add_weld:
    parent: world
    child: obstacle::obstacle
    X_PC:
      translation: [0.6, 0.0, 0.0]

- add_model:
    name: panda_left
    file: package://bimanual/panda/panda_arm_hand.urdf
    default_joint_positions: &q_ready
      panda_joint1: [0.0]
      panda_joint2: [-0.7853981633974483]
      panda_joint3: [0.0]
      panda_joint4: [-2.356194490192345]
      panda_joint5: [0.0]
      panda_joint6: [1.5707963267948966]
      panda_joint7: [0.7853981633974483]
      panda_finger_joint1: [0.04]
      panda_finger_joint2: [0.04]
- add_weld:
    parent: world
    child: panda_left::panda_link0
    X_PC:
      translation: [0.0, 0.35, 0.0]

- add_model:
    name: panda_right
    file: package://bimanual/panda/panda_arm_hand.urdf
    default_joint_positions: *q_ready
- add_weld:
    parent: world
    child: panda_right::panda_link0
    X_PC:
      translation: [0.0, -0.35, 0.0]

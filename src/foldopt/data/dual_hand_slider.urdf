<?xml version="1.0"?>
<!-- foldopt's built-in robot: two hands, each on a slider along x with a wrist bending joint
     about y. Hand k's grasp frame sits 0.2 m from its wrist axis; at wrist_k = 0 the hand points
     along +x. Hand 2's base is offset along +y by the hand spacing L: foldopt rewrites the
     value HAND_SPACING below when it loads the model (default L = (cols - 1) * link).
     Limits are defaults; a problem file may override them. -->
<robot name="dual_hand_slider">
  <link name="world"/>

  <link name="carriage_1"><inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
  <link name="hand_1"><inertial><mass value="0.5"/><origin xyz="0.1 0 0"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
  <link name="grasp_1"/>
  <joint name="slider_1" type="prismatic">
    <parent link="world"/><child link="carriage_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.4" upper="0.4" velocity="2.0" effort="1000"/>
  </joint>
  <joint name="wrist_1" type="revolute">
    <parent link="carriage_1"/><child link="hand_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" velocity="31.41592653589793" effort="100"/>
  </joint>
  <joint name="grasp_1_fixed" type="fixed">
    <parent link="hand_1"/><child link="grasp_1"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>

  <link name="carriage_2"><inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
  <link name="hand_2"><inertial><mass value="0.5"/><origin xyz="0.1 0 0"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
  <link name="grasp_2"/>
  <joint name="slider_2" type="prismatic">
    <parent link="world"/><child link="carriage_2"/>
    <origin xyz="0 HAND_SPACING 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.4" upper="0.4" velocity="2.0" effort="1000"/>
  </joint>
  <joint name="wrist_2" type="revolute">
    <parent link="carriage_2"/><child link="hand_2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" velocity="31.41592653589793" effort="100"/>
  </joint>
  <joint name="grasp_2_fixed" type="fixed">
    <parent link="hand_2"/><child link="grasp_2"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
</robot>

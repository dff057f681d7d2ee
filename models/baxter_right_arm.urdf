<?xml version="1.0"?>
<!-- Rethink Baxter right arm, written by drake-constrained from the numbers of
     baxter_description 1.2.0 (see docs/model.md). Cylinders stand in for meshes.
     Joint limits are the paper's Table 1; efforts are baxter_description's. -->
<robot name="baxter_right_arm" xmlns:drake="http://drake.mit.edu">
  <material name="red"><color rgba="0.75 0.1 0.1 1"/></material>
  <material name="grey"><color rgba="0.3 0.3 0.3 1"/></material>
  <material name="dark"><color rgba="0.1 0.1 0.1 1"/></material>
  <link name="base"/>
  <link name="torso">
    <visual><origin xyz="0 0 -0.35" rpy="0 0 0"/><geometry><box size="0.3 0.3 0.7"/></geometry><material name="dark"/></visual>
  </link>
  <link name="right_arm_mount"/>
  <joint name="torso_t0" type="fixed"><parent link="base"/><child link="torso"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <joint name="right_torso_arm_mount" type="fixed"><parent link="torso"/><child link="right_arm_mount"/><origin xyz="0.024645 -0.219645 0.118588" rpy="0 0 -0.7854"/></joint>
  <link name="right_upper_shoulder">
    <inertial><origin xyz="0.01783 0.00086 0.19127" rpy="0 0 0"/><mass value="5.70044"/><inertia ixx="0.04709102262" ixy="0.00012787556" ixz="0.00614870039" iyy="0.03766976455" iyz="0.00078086899" izz="0.03595988478"/></inertial>
    <visual><origin xyz="0 0 0.1361" rpy="0 0 0"/><geometry><cylinder length="0.2722" radius="0.06"/></geometry><material name="red"/></visual>
    <collision><origin xyz="0 0 0.1361" rpy="0 0 0"/><geometry><cylinder length="0.2722" radius="0.06"/></geometry></collision>
  </link>
  <link name="right_lower_shoulder">
    <inertial><origin xyz="0.06845 0.00269 -0.00529" rpy="0 0 0"/><mass value="3.22698"/><inertia ixx="0.01175209419" ixy="-0.00030096398" ixz="0.00207675762" iyy="0.0278859752" iyz="-0.00018821993" izz="0.02078749298"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry></collision>
    <visual><origin xyz="0.2435 0 0" rpy="1.57079632679 0 1.57079632679"/><geometry><cylinder length="0.273" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0.2435 0 0" rpy="1.57079632679 0 1.57079632679"/><geometry><cylinder length="0.273" radius="0.06"/></geometry></collision>
  </link>
  <link name="right_upper_elbow">
    <inertial><origin xyz="-0.00276 0.00132 0.18086" rpy="0 0 0"/><mass value="4.31272"/><inertia ixx="0.02661733557" ixy="0.00029270634" ixz="0.00392189887" iyy="0.02844355207" iyz="0.0010838933" izz="0.01248008322"/></inertial>
    <visual><origin xyz="0 0 -0.0535" rpy="0 0 0"/><geometry><cylinder length="0.107" radius="0.06"/></geometry><material name="red"/></visual>
    <collision><origin xyz="0 0 -0.0535" rpy="0 0 0"/><geometry><cylinder length="0.107" radius="0.06"/></geometry></collision>
  </link>
  <link name="right_lower_elbow">
    <inertial><origin xyz="0.02611 0.00159 -0.01117" rpy="0 0 0"/><mass value="2.07206"/><inertia ixx="0.00711582686" ixy="0.00036036173" ixz="0.0007459496" iyy="0.01318227876" iyz="-0.00019663418" izz="0.00926852064"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.1" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.1" radius="0.06"/></geometry></collision>
    <visual><origin xyz="0.224 0 0" rpy="1.57079632679 0 1.57079632679"/><geometry><cylinder length="0.272" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0.224 0 0" rpy="1.57079632679 0 1.57079632679"/><geometry><cylinder length="0.272" radius="0.06"/></geometry></collision>
  </link>
  <link name="right_upper_forearm">
    <inertial><origin xyz="-0.00168 0.0046 0.13952" rpy="0 0 0"/><mass value="2.24665"/><inertia ixx="0.01667742825" ixy="0.00018403705" ixz="0.00018657629" iyy="0.01675457264" iyz="-0.00064732352" izz="0.0037463115"/></inertial>
    <visual><origin xyz="0 0 -0.044" rpy="0 0 0"/><geometry><cylinder length="0.088" radius="0.06"/></geometry><material name="red"/></visual>
    <collision><origin xyz="0 0 -0.044" rpy="0 0 0"/><geometry><cylinder length="0.088" radius="0.06"/></geometry></collision>
  </link>
  <link name="right_lower_forearm">
    <inertial><origin xyz="0.06041 0.00697 0.006" rpy="0 0 0"/><mass value="1.60979"/><inertia ixx="0.00387607152" ixy="-0.00044384784" ixz="-0.00021115038" iyy="0.00700537914" iyz="0.00015348067" izz="0.0055275524"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.1" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.1" radius="0.06"/></geometry></collision>
  </link>
  <link name="right_wrist">
    <inertial><origin xyz="0.00198 0.00125 0.01855" rpy="0 0 0"/><mass value="0.35093"/><inertia ixx="0.00025289155" ixy="0.00000575311" ixz="-0.00000159345" iyy="0.0002688601" iyz="-0.00000519818" izz="0.0003074118"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.165" radius="0.06"/></geometry><material name="red"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.165" radius="0.06"/></geometry></collision>
  </link>
  <link name="right_hand">
    <inertial><origin xyz="0.01093 0.00042 -0.01532" rpy="0 0 0"/><mass value="0.19125"/><inertia ixx="0.00017588" ixy="0.00000147073" ixz="0.0000243633" iyy="0.00021166377" iyz="0.00000172689" izz="0.00023745397"/></inertial>
    <visual><origin xyz="0 0 -0.0232" rpy="0 0 0"/><geometry><cylinder length="0.0464" radius="0.04"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 -0.0232" rpy="0 0 0"/><geometry><cylinder length="0.0464" radius="0.04"/></geometry></collision>
  </link>
  <joint name="right_s0" type="revolute"><parent link="right_arm_mount"/><child link="right_upper_shoulder"/><origin xyz="0.055695 0 0.011038" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.7" upper="1.7" velocity="2.0" effort="50"/></joint>
  <joint name="right_s1" type="revolute"><parent link="right_upper_shoulder"/><child link="right_lower_shoulder"/><origin xyz="0.069 0 0.27035" rpy="-1.57079632679 0 0"/><axis xyz="0 0 1"/><limit lower="-2.14" upper="1.04" velocity="2.0" effort="50"/></joint>
  <joint name="right_e0" type="revolute"><parent link="right_lower_shoulder"/><child link="right_upper_elbow"/><origin xyz="0.102 0 0" rpy="1.57079632679 0 1.57079632679"/><axis xyz="0 0 1"/><limit lower="-3.02" upper="3.02" velocity="2.0" effort="50"/></joint>
  <joint name="right_e1" type="revolute"><parent link="right_upper_elbow"/><child link="right_lower_elbow"/><origin xyz="0.069 0 0.26242" rpy="-1.57079632679 -1.57079632679 0"/><axis xyz="0 0 1"/><limit lower="-0.05" upper="2.61" velocity="4.0" effort="50"/></joint>
  <joint name="right_w0" type="revolute"><parent link="right_lower_elbow"/><child link="right_upper_forearm"/><origin xyz="0.10359 0 0" rpy="1.57079632679 0 1.57079632679"/><axis xyz="0 0 1"/><limit lower="-3.05" upper="3.05" velocity="4.0" effort="15"/></joint>
  <joint name="right_w1" type="revolute"><parent link="right_upper_forearm"/><child link="right_lower_forearm"/><origin xyz="0.01 0 0.2707" rpy="-1.57079632679 -1.57079632679 0"/><axis xyz="0 0 1"/><limit lower="-1.57" upper="2.09" velocity="4.0" effort="15"/></joint>
  <joint name="right_w2" type="revolute"><parent link="right_lower_forearm"/><child link="right_wrist"/><origin xyz="0.115975 0 0" rpy="1.57079632679 0 1.57079632679"/><axis xyz="0 0 1"/><limit lower="-3.05" upper="3.05" velocity="4.0" effort="15"/></joint>
  <joint name="right_hand" type="fixed"><parent link="right_wrist"/><child link="right_hand"/><origin xyz="0 0 0.11355" rpy="0 0 0"/></joint>
  <link name="right_gripper_base"/>
  <joint name="right_gripper_base" type="fixed"><parent link="right_hand"/><child link="right_gripper_base"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <link name="right_gripper"/>
  <joint name="right_endpoint" type="fixed"><parent link="right_gripper_base"/><child link="right_gripper"/><origin xyz="0 0 0.025" rpy="0 0 0"/></joint>
  <transmission name="right_s0_trans"><type>transmission_interface/SimpleTransmission</type><joint name="right_s0"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="right_s0_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="right_s1_trans"><type>transmission_interface/SimpleTransmission</type><joint name="right_s1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="right_s1_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="right_e0_trans"><type>transmission_interface/SimpleTransmission</type><joint name="right_e0"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="right_e0_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="right_e1_trans"><type>transmission_interface/SimpleTransmission</type><joint name="right_e1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="right_e1_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="right_w0_trans"><type>transmission_interface/SimpleTransmission</type><joint name="right_w0"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="right_w0_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="right_w1_trans"><type>transmission_interface/SimpleTransmission</type><joint name="right_w1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="right_w1_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="right_w2_trans"><type>transmission_interface/SimpleTransmission</type><joint name="right_w2"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="right_w2_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <!-- The collision cylinders of neighbouring links overlap at every joint, as in
       baxter_description: the arm does not collide with itself. -->
  <drake:collision_filter_group name="right_arm">
    <drake:member link="right_upper_shoulder"/>
    <drake:member link="right_lower_shoulder"/>
    <drake:member link="right_upper_elbow"/>
    <drake:member link="right_lower_elbow"/>
    <drake:member link="right_upper_forearm"/>
    <drake:member link="right_lower_forearm"/>
    <drake:member link="right_wrist"/>
    <drake:member link="right_hand"/>
    <drake:ignored_collision_filter_group name="right_arm"/>
  </drake:collision_filter_group>
</robot>

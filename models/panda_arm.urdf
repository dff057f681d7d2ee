<?xml version="1.0"?>
<!-- Franka Emika Panda arm, written by drake-constrained from published kinematic data
     (not from Franka's meshes or URDF).

     Kinematics: the modified (Craig) Denavit-Hartenberg table of Franka's documentation,
     "Robot and interface specifications" (frankaemika.github.io/docs/control_parameters.html):
       joint  a [m]     d [m]   alpha [rad]
       1      0         0.333   0
       2      0         0       -pi/2
       3      0         0.316   pi/2
       4      0.0825    0       pi/2
       5      -0.0825   0.384   -pi/2
       6      0         0       pi/2
       7      0.088     0       pi/2
       flange 0         0.107   0
     Each row gives T_(i-1,i) = RotX(alpha) TransX(a) RotZ(theta_i) TransZ(d), written
     as a URDF joint origin xyz = (a, -d sin alpha, d cos alpha), rpy = (alpha, 0, 0),
     and axis z. panda_linkI is DH frame I (its origin on joint I's axis).
     Limits (same page): q1, q3, q5, q7 +-2.8973; q2 +-1.7628; q4 -3.0718..-0.0698;
     q6 -0.0175..3.7525 rad; speeds 2.175 (joints 1-4), 2.61 (5-7) rad/s; torques
     87 (1-4), 12 (5-7) N m.

     Geometry and inertias are APPROXIMATE: one cylinder per joint housing and one per
     link segment (joint origin to the next joint origin); masses are rounded values of
     the published identified ones (about 5.0, 0.65, 3.2, 3.6, 1.2, 1.7, 0.74 kg) and each
     link's inertia is that of a solid cylinder of its segment. Good enough for the
     dynamic internal loop's servo, not for identification or torque-level work.

     Frames: panda_link0 (base, welded to the world), panda_link8 (the flange, 0.107 m
     along joint 7's axis), and a straight instrument on the flange for the surgery
     scenario: panda_instrument (a 0.25 m x 8 mm shaft along the flange's z, 0.1 kg) with
     panda_instrument_tip at its end, 0.357 m from panda_link7's origin along its z.
     No hand: Franka's gripper is not modelled. -->
<robot name="panda_arm" xmlns:drake="http://drake.mit.edu">
  <material name="white"><color rgba="0.9 0.9 0.9 1"/></material>
  <material name="grey"><color rgba="0.35 0.35 0.35 1"/></material>
  <material name="steel"><color rgba="0.7 0.7 0.75 1"/></material>
  <link name="panda_link0">
    <inertial><origin xyz="0 0 0.07" rpy="0 0 0"/><mass value="3.0"/><inertia ixx="0.0076" ixy="0" ixz="0" iyy="0.0076" iyz="0" izz="0.0054"/></inertial>
    <visual><origin xyz="0 0 0.07" rpy="0 0 0"/><geometry><cylinder length="0.14" radius="0.06"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0.07" rpy="0 0 0"/><geometry><cylinder length="0.14" radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link1">
    <inertial><origin xyz="0 0 -0.0965" rpy="0 0 0"/><mass value="4.97"/><inertia ixx="0.0199003" ixy="0" ixz="0" iyy="0.0199003" iyz="0" izz="0.008946"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry></collision>
    <visual><origin xyz="0 0 -0.0965" rpy="0 0 -1.5707963267949"/><geometry><cylinder length="0.193" radius="0.06"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.0965" rpy="0 0 -1.5707963267949"/><geometry><cylinder length="0.193" radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link2">
    <inertial><origin xyz="0 -0.158 0" rpy="0 0 0"/><mass value="0.65"/><inertia ixx="0.00599387" ixy="0" ixz="0" iyy="0.00117" iyz="2.95377e-19" izz="0.00599387"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry></collision>
    <visual><origin xyz="0 -0.158 0" rpy="0.785398163397448 1.5707963267949 -0.785398163397448"/><geometry><cylinder length="0.316" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 -0.158 0" rpy="0.785398163397448 1.5707963267949 -0.785398163397448"/><geometry><cylinder length="0.316" radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link3">
    <inertial><origin xyz="0.04125 0 0" rpy="0 0 0"/><mass value="3.23"/><inertia ixx="0.005814" ixy="0" ixz="0" iyy="0.006783" iyz="0" izz="0.006783"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry></collision>
    <visual><origin xyz="0.04125 0 0" rpy="0 1.5707963267949 0"/><geometry><cylinder length="0.0825" radius="0.06"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0.04125 0 0" rpy="0 1.5707963267949 0"/><geometry><cylinder length="0.0825" radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link4">
    <inertial><origin xyz="-0.04125 0.192 0" rpy="0 0 0"/><mass value="3.59"/><inertia ixx="0.0474875" ixy="0.00881407" ixz="5.39706e-19" iyy="0.00835565" iyz="-2.51209e-18" izz="0.0493811"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.06"/></geometry></collision>
    <visual><origin xyz="-0.04125 0.192 0" rpy="1.5707963267949 0 -2.92996584482416"/><geometry><cylinder length="0.392762332715346" radius="0.06"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="-0.04125 0.192 0" rpy="1.5707963267949 0 -2.92996584482416"/><geometry><cylinder length="0.392762332715346" radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.23"/><inertia ixx="0.00224475" ixy="0" ixz="0" iyy="0.00224475" iyz="0" izz="0.0015375"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.05"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.05"/></geometry></collision>
  </link>
  <link name="panda_link6">
    <inertial><origin xyz="0.044 0 0" rpy="0 0 0"/><mass value="1.67"/><inertia ixx="0.0020875" ixy="0" ixz="0" iyy="0.00304775" iyz="0" izz="0.00304775"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.05"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.05"/></geometry></collision>
    <visual><origin xyz="0.044 0 0" rpy="0 1.5707963267949 0"/><geometry><cylinder length="0.088" radius="0.05"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0.044 0 0" rpy="0 1.5707963267949 0"/><geometry><cylinder length="0.088" radius="0.05"/></geometry></collision>
  </link>
  <link name="panda_link7">
    <inertial><origin xyz="0 0 0.0535" rpy="0 0 0"/><mass value="0.74"/><inertia ixx="0.00126263" ixy="0" ixz="0" iyy="0.00126263" iyz="0" izz="0.00074925"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.045"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder length="0.12" radius="0.045"/></geometry></collision>
    <visual><origin xyz="0 0 0.0535" rpy="0 0 -1.5707963267949"/><geometry><cylinder length="0.107" radius="0.045"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0.0535" rpy="0 0 -1.5707963267949"/><geometry><cylinder length="0.107" radius="0.045"/></geometry></collision>
  </link>
  <joint name="panda_joint1" type="revolute"><parent link="panda_link0"/><child link="panda_link1"/><origin xyz="0 0 0.333" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/></joint>
  <joint name="panda_joint2" type="revolute"><parent link="panda_link1"/><child link="panda_link2"/><origin xyz="0 0 0" rpy="-1.5707963267949 0 0"/><axis xyz="0 0 1"/><limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87"/></joint>
  <joint name="panda_joint3" type="revolute"><parent link="panda_link2"/><child link="panda_link3"/><origin xyz="0 -0.316 0" rpy="1.5707963267949 0 0"/><axis xyz="0 0 1"/><limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/></joint>
  <joint name="panda_joint4" type="revolute"><parent link="panda_link3"/><child link="panda_link4"/><origin xyz="0.0825 0 0" rpy="1.5707963267949 0 0"/><axis xyz="0 0 1"/><limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87"/></joint>
  <joint name="panda_joint5" type="revolute"><parent link="panda_link4"/><child link="panda_link5"/><origin xyz="-0.0825 0.384 0" rpy="-1.5707963267949 0 0"/><axis xyz="0 0 1"/><limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/></joint>
  <joint name="panda_joint6" type="revolute"><parent link="panda_link5"/><child link="panda_link6"/><origin xyz="0 0 0" rpy="1.5707963267949 0 0"/><axis xyz="0 0 1"/><limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12"/></joint>
  <joint name="panda_joint7" type="revolute"><parent link="panda_link6"/><child link="panda_link7"/><origin xyz="0.088 0 0" rpy="1.5707963267949 0 0"/><axis xyz="0 0 1"/><limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/></joint>
  <link name="panda_link8"/>
  <joint name="panda_joint8" type="fixed"><parent link="panda_link7"/><child link="panda_link8"/><origin xyz="0 0 0.107" rpy="0 0 0"/></joint>
  <link name="panda_instrument">
    <inertial><origin xyz="0 0 0.125" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="0.000521233" ixy="0" ixz="0" iyy="0.000521233" iyz="0" izz="8e-07"/></inertial>
    <visual><origin xyz="0 0 0.125" rpy="0 0 0"/><geometry><cylinder length="0.25" radius="0.004"/></geometry><material name="steel"/></visual>
    <collision><origin xyz="0 0 0.125" rpy="0 0 0"/><geometry><cylinder length="0.25" radius="0.004"/></geometry></collision>
  </link>
  <joint name="panda_instrument_mount" type="fixed"><parent link="panda_link8"/><child link="panda_instrument"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <link name="panda_instrument_tip"/>
  <joint name="panda_instrument_tip" type="fixed"><parent link="panda_instrument"/><child link="panda_instrument_tip"/><origin xyz="0 0 0.25" rpy="0 0 0"/></joint>
  <transmission name="panda_joint1_trans"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_joint1_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="panda_joint2_trans"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint2"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_joint2_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="panda_joint3_trans"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint3"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_joint3_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="panda_joint4_trans"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint4"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_joint4_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="panda_joint5_trans"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint5"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_joint5_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="panda_joint6_trans"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint6"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_joint6_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <transmission name="panda_joint7_trans"><type>transmission_interface/SimpleTransmission</type><joint name="panda_joint7"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="panda_joint7_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <!-- Neighbouring links' cylinders overlap at every joint: the arm does not collide
       with itself. -->
  <drake:collision_filter_group name="panda_arm">
    <drake:member link="panda_link0"/>
    <drake:member link="panda_link1"/>
    <drake:member link="panda_link2"/>
    <drake:member link="panda_link3"/>
    <drake:member link="panda_link4"/>
    <drake:member link="panda_link5"/>
    <drake:member link="panda_link6"/>
    <drake:member link="panda_link7"/>
    <drake:member link="panda_instrument"/>
    <drake:ignored_collision_filter_group name="panda_arm"/>
  </drake:collision_filter_group>
</robot>

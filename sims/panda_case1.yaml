# Case I's path shape (eq. 47) on the Franka Emika Panda (models/panda_arm.urdf), with a
# plane constraint on a point of link 4. Worked example of docs/own_robot.md: every
# robot-specific setting is in this file; nothing in the package knows about the Panda.
name: panda_case1
robot:
  model: panda_arm.urdf              # relative paths are taken from models/
  joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4,
                panda_joint5, panda_joint6, panda_joint7]   # base to tip
  base_frame: panda_link0            # welded to the world: W
  end_effector_frame: panda_link8    # the flange, 0.107 m along joint 7's axis
  constraint_joint: 4                # k: C is on the link joint 4 moves (F_4 = panda_link4)
  constraint_offset: [0.0, 0.10, 0.0]  # p_KC in F_4 [m]: 0.1 m down the forearm
  # q_lower, q_upper, v_max: omitted, so the URDF's (Franka's published) limits.
  name: panda
# A comfortable pose away from the joint limits and from end-effector singularities
# (singular values of Jv_WE 0.73, 0.63, 0.24 m). theta4 must be negative on the Panda.
q0: [0.2, -0.4, 0.5, -2.1, -0.2, 1.9, 0.8]   # theta(0) [rad]
period: 0.01                         # control period T [s]
duration: 40.0                       # t_f [s]
trajectory:
  shape: smooth
  amplitude: [0.015, 0.066, 0.030]   # the paper's [m], around p_e(q0)
  period: 40.0
constraint:
  kind: plane
  # C keeps off F_4's x axis at q0, which here is nearly vertical (-0.02, -0.25, -0.97):
  # the elbow point moves in a fixed, almost horizontal plane.
  H: [[1, 0, 0, 0, 0, 0]]
  gain: 10.0
controller:
  kind: kinematic
  K_p: [2.5, 3.0, 3.75]
  K_k: 0.0
  K_r: 0.0
  alpha: 0.5
  delta: 0.001
  velocity_bound: 0.5
internal_loop:
  kind: ideal

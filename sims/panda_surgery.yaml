# Minimally invasive surgery, the case the paper motivates: the Panda holds a straight
# instrument (models/panda_arm.urdf: a 0.25 m shaft on the flange) whose shaft must pass
# through a fixed insertion point (trocar), while its tip follows a small path inside.
#
# The insertion point is C = 0.15 m down the shaft from the flange, a material point of
# link 7 (the instrument is rigid on it: k = 7 = n). The `point` kind with m = 2 holds C
# on the world line through C(q0) along the shaft's axis at q0 (F_7's z): H's rows are
# F_7's x and y, the two directions across the shaft. C may slide along that line (the
# insertion depth changes) and the shaft may pivot about C. This is not quite a remote
# centre of motion: when the shaft tilts and C slides, the shaft leaves the fixed point
# by about (slide x tilt), ~0.3 mm on this path; docs/own_robot.md and
# experiments/surgery_insertion_point.py measure it.
name: panda_surgery
robot:
  model: panda_arm.urdf
  joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4,
                panda_joint5, panda_joint6, panda_joint7]
  base_frame: panda_link0
  end_effector_frame: panda_instrument_tip   # 0.10 m past the insertion point
  constraint_joint: 7
  constraint_offset: [0.0, 0.0, 0.257]       # p_KC in F_7 [m]: flange 0.107 + 0.15
  name: panda_instrument
# Instrument pointing down (shaft axis (-0.02, 0.06, -1.00) in W), elbow well bent.
q0: [0.2, -0.2, 0.1, -2.3, 0.1, 2.1, 0.8]
period: 0.01
duration: 20.0
trajectory:
  shape: smooth
  amplitude: [0.003, 0.005, 0.004]   # a few mm around p_e(q0) [m]
  period: 20.0
constraint:
  kind: point
  H: [[1, 0, 0, 0, 0, 0],
      [0, 1, 0, 0, 0, 0]]
  gain: 10.0
controller:
  kind: kinematic
  K_p: [2.5, 3.0, 3.75]
  alpha: 0.5
  delta: 0.0002                     # sqp/qp tube half-width [m]: 0.2 mm, the path is mm
  velocity_bound: 0.5
internal_loop:
  kind: ideal

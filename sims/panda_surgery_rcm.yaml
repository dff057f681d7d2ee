# Minimally invasive surgery with a true remote centre of motion: as
# panda_surgery.yaml (the Panda's instrument, tip tracking a path of a few mm), but the
# shaft's line must pass through the fixed insertion point P = C(q0) while C slides
# along the shaft: the `rcm` kind, H's rows the two directions across the shaft (F_7's
# x and y). f is then the offset of P from the shaft's line across it [m]: what a
# trocar needs (experiments/surgery_insertion_point.py --scenario panda_surgery_rcm).
name: panda_surgery_rcm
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
  kind: rcm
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

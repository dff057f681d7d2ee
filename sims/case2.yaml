# Case II: case I with every sinusoid replaced by its triangle wave (corners) around p(0) = p_e(theta(0)).
# Every key is a field of drake_constrained.scenario.Scenario; omitted keys take
# their defaults. Override any of them from the CLI (e.g. --set controller.alpha=0.3).
name: case2
q0: [0.0, -0.5235987755982988, 1.5707963267948966, 0.7853981633974483,
     -1.0471975511965976, 0.7853981633974483, 0.0]   # theta(0) [rad]
period: 0.01          # control period T [s] (100 Hz, not given by the paper)
duration: 40.0        # t_f [s]
trajectory:
  shape: triangle
  amplitude: [0.015, 0.066, 0.030]   # [m]
  period: 40.0                       # 2 pi / omega [s]
constraint:
  kind: plane                        # plane | point | body
  H: [[1, 0, 0, 0, 0, 0]]            # eq. 45, in F_c, [v; omega]
  gain: 10.0                         # drift feedback k_c [1/s]
controller:
  kind: kinematic
  K_p: [2.5, 3.0, 3.75]              # [1/s]
  K_k: 0.0
  K_r: 0.0
  alpha: 0.5
  delta: 0.001                       # tracking tube half-width [m]
  velocity_bound: 0.5                # [rad/s]
  solver: snopt
  kink_branch: 1
internal_loop:
  kind: ideal                        # ideal | dynamic
  time_step: 0.001                   # dynamic plant and servo step [s]
  servo_gain: 100.0                  # [1/s]

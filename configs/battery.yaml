# diamond_ocp battery-sorting example (keys: docs/reference.md, Config): an estimate of a
# Diamond-sized robot moving an 18650-size cell (about 50 g) over an Adept-like
# 25 / 305 / 25 mm path. Not the paper's numbers (its Section 6 is not available).
robot:
  l1: 0.25          # proximal arm length [m]
  l2: 0.60          # distal parallelogram length [m]
  e_base: 0.10      # half spacing of the actuated joint axes [m]
  e_platform: 0.05  # half spacing of the platform joints [m]
  I_arm: 0.0608     # arm + rotor + reducer inertia about the joint axis [kg m^2]
  m_arm: 1.0        # proximal arm mass [kg]
  l_c: 0.125        # arm centre of mass distance from the joint axis [m]
  m_dist: 0.30      # one distal parallelogram [kg]
  m_platform: 0.40  # platform + gripper [kg]
  m_payload: 0.05   # battery cell [kg]
  g: 9.81           # gravity [m/s^2], optional, default 9.81
limits:
  tau_max: 20.0     # [N m]
  qd_max: 6.0       # [rad/s], optional
  jerk_max: 1000.0  # path jerk [m/s^3], optional (absent or null: no jerk limit)
  # optional, absent here: joint_jerk_max [rad/s^3], tau_rate_max [N m/s] (method jerk),
  # accel_max [m/s^2] and speed_max [m/s] (the platform's, Euclidean norms)
path:
  pick: [-0.1525, -0.72]   # [m]
  place: [0.1525, -0.72]   # [m]
  lift: 0.025              # horizontal segment height above the pick point [m]
  corner: 0.0125           # corner size x1 = y1 [m]
solver:
  method: jerk      # convex | jerk | phase_plane; default: jerk if jerk_max is set, else convex
  N: 200            # intervals of the starting grid, optional, default 200
  tol: 1.0e-4       # relative error of the traversal time accepted (the grid is refined
                    # until the estimate is below it), optional; null: the N grid alone
  nlp_solver: fast  # fast (default; Ipopt where it fails) | ipopt
output:
  sample_rate: 1000 # [Hz], optional, default 1000

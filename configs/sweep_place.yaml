# Traversal-time map of the battery robot over the place position on the conveyor
# (python -m diamond_ocp sweep configs/battery.yaml configs/sweep_place.yaml).
# Keys: any number of the config (docs/reference.md) or a point coordinate; values as a list or an
# evenly spaced range {start, stop, num} (both ends included); combined as a grid.
method: jerk            # optional; default: the config's solver.method
N: 200                  # optional; default: the config's solver.N
vary:
  path.place[0]: {start: 0.0, stop: 0.35, num: 8}     # [m] conveyor direction
  path.place[1]: {start: -0.80, stop: -0.72, num: 5}  # [m] place height

"""The planning methods: each turns a problem into a Result (convex, jerk, and the
paper's phase-plane baseline with its jerk-limited variant)."""

"""Arm inverse kinematics (placo on Pinocchio), jerk-limited smoothing (ruckig), retargeting."""

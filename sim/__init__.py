"""MuJoCo simulation of a Spot with arm in a mock drug lab: the robot the server drives."""

"""The hardware layer: the contracts for a robot, a stereo camera and input devices,
the robot's description (URDF, joints, named poses) and the registry of backends."""

"""The arm's control loop in a process of its own: the IK, the smoothing and the arm's
commands outside the server's interpreter, fed through shared memory."""

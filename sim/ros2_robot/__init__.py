"""A robot of another make for the ROS 2 backend: a MuJoCo wheeled base in its own
process, speaking ROS 2 over DDS as a real one does (`teleop sim ros2`)."""

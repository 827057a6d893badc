"""Any ROS 2 robot as a robot backend, over DDS (teleop_dds) without a ROS installation:
the base by `cmd_vel` and `odom`, the arm by a joint trajectory controller and
`joint_states`, the robot's URDF from `robot_description`."""

"""ROS 2 on the wire without a ROS installation: the standard messages as DDS types
under ROS 2's names, its QoS profiles and topic naming, over Cyclone DDS."""

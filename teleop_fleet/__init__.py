"""Several robots, one mission: the control station and each robot's link to it over Zenoh."""

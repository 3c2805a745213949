"""What the ground station shows: the monitor's view model and text rendering (`view`), free of ROS."""

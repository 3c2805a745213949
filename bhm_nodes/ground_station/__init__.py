"""What the ground station shows, free of ROS: the monitor's view model and text rendering
(`view`), and which messages a slow link gets (`decimation`)."""

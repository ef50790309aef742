"""Messages to the autopilot and ground station: STATUSTEXT, ROI and waypoint marking."""

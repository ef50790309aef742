"""Software-in-the-loop peers for tests and the demo: a MAVLink fake autopilot and scene renderer."""

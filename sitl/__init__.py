"""Software-in-the-loop peers for tests and the demo.

A MAVLink fake autopilot, known-truth scenes, an RTSP server and the `sard demo` driver.
"""

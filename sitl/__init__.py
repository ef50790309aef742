"""Software-in-the-loop peers for tests and the demo.

A MAVLink fake autopilot, known-truth scenes, an RTSP server, a verifying webhook receiver
and the `sard demo` driver.
"""

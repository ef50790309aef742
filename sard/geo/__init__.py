"""Geolocation: pixel + pose → GPS fix, with uncertainty and multi-frame fusion (pure numpy, no I/O)."""

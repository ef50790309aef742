"""Tracking people across frames and confirming them (N hits in M frames)."""

"""`sard fleet`: the ground station's merged list of persons from several drones over MQTT."""

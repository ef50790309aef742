"""sard — search-and-rescue daemon: detect people from a drone, geolocate them, raise one alert."""

__version__ = "0.1.0"

"""skind: real-time control daemon for a skin-covered robot arm."""

__version__ = "0.1.0"

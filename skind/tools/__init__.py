"""Offline tools around the daemon: scenario benchmarks and session recording."""

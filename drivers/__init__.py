"""Byte-level protocols (python-can and the standard library only)."""

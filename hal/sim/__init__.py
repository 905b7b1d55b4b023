"""Simulation: the pybullet world, its sensing world and the emulated skin."""

"""Simulation: the pybullet world, its sensing world, the emulated skin, the arm that steps them."""

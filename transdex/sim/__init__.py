"""Simulated rig: glassware, pybullet scene pieces, cameras and sensor models (depth, tactile)."""

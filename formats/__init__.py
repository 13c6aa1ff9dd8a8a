"""Readers and writers for every file TransDex reads or writes.

Plain Python, numpy and the format libraries only: no torch, no pybullet, so any tool can read
TransDex files quickly. Validation happens here, once, where bytes become objects.
"""

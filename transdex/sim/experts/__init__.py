"""Scripted teleoperation experts for the paper's three tasks, one module each, behind one registry."""

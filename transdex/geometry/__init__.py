"""Rigid transforms, forward kinematics and taxel geometry of the TransDex robot (numpy only)."""

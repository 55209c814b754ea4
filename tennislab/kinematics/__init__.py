"""Batched torch kinematics: rotation conversions and forward kinematics of the skeleton."""

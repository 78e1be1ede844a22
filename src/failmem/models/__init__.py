"""Observation encoders, SNAIL, the memory reader and the policies."""

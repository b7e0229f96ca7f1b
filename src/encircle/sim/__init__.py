"""Simulation hosts: the seeded broadcast medium and the multi-drone world."""

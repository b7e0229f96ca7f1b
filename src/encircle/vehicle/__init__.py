"""Vehicles: one interface, a simulated quadrotor model, a MAVLink backend and a MAVLink copter."""

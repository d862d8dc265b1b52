"""Kalman filters for the vehicle and the car (numpy, filterpy only; no clock, no I/O)."""

"""Kalman filters for the vehicle and the car (numpy only, no clock, no I/O).

The Kalman updates are filterpy's, written out and tested bit for bit against it (filterpy is a test
dependency: importing filterpy.kalman loads scipy.stats)."""

"""A simulated world (nonlinear quadrotor, autopilot, car) that speaks real MAVLink.

Never imports `planner` or `estimation`: a mock sharing the controller's code could not catch
the controller's mistakes.
"""

"""The planner's own exception (it may not import `companion`)."""


class PlanningError(ValueError):
    """Bad planner input: wrong shape, non-finite value, invalid configuration."""

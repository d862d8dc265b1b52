"""The paper's planner: pure functions of time and state (numpy, scipy, piqp only)."""

"""Errors the CLI turns into one-line messages and exit codes.

The pure packages (`planner`, `estimation`) raise their own exceptions (they may not import
this module); `companion.cli` maps every known error type to an exit code in one place.
"""


class ChaseError(Exception):
    """A runtime failure the operator should read as one line (exit code 1)."""

    exit_code = 1


class UsageError(ChaseError):
    """Bad command-line usage: unknown scenario, non-positive horizon, ... (exit code 2)."""

    exit_code = 2


class ConfigError(UsageError):
    """Bad configuration: unknown key or wrong type, naming the key path (exit code 2)."""

"""User-facing errors: each is printed as one line (what, where, what to do) and exits with its code."""
from __future__ import annotations

EXIT_INPUT = 2  # bad input: params, logs, connection strings, ports
EXIT_INTERRUPTED = 130


class MavAhrsError(Exception):
    """Base class: ``str(e)`` is the one-line message, ``exit_code`` the process exit status."""

    exit_code = EXIT_INPUT


class ParamsError(MavAhrsError):
    """A params YAML is missing, malformed or has a bad key/value."""


class LogError(MavAhrsError):
    """A log file is missing, empty, unreadable or lacks the messages needed."""

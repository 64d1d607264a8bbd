"""The master's errors: each message names the quantity at fault and, where it can, the fix."""

from __future__ import annotations


class CosimError(Exception):
    """Base class of every error the master reports to the user (never as a traceback)."""

    exit_code = 1


class ScenarioError(CosimError):
    """The scenario is wrong: found before any FMU is loaded."""

    exit_code = 2


class MissingToolError(CosimError):
    """This machine lacks a tool the command needs (a working C compiler for the native
    FMUs): found before anything runs, said with how to get it; exit code 2, as for every
    command (`fivebar build --native`, `run`/`sweep`/`export-ssp --native`, `design`)."""

    exit_code = 2


class FmuArchiveError(ScenarioError):
    """An FMU file is missing, unreadable or unsafe to extract."""


class SimulationError(CosimError):
    """An FMU failed while the system ran (or was being set up).

    The message leads with the FMU's own explanation (`cause`: the lines it logged at status
    Error, or Fatal when it logged no Error), then the master's account in parentheses: the
    instance, the FMI function, its status, the time. The FMU's other log lines (pythonfmu's
    generic "Fatal py exception encountered", info lines) are kept in `log_lines` and shown
    only by `--verbose`.
    """

    def __init__(self, message: str, instance: str | None = None, time: float | None = None,
                 function: str | None = None, status: int | None = None,
                 log_lines: tuple[str, ...] = (), cause: tuple[str, ...] = ()) -> None:
        self.instance = instance
        self.time = time
        self.function = function
        self.status = status
        self.log_lines = tuple(log_lines)
        self.cause = tuple(cause)
        text = message
        if self.cause:
            text = "\n".join(self.cause) + f"\n  ({message})"
        super().__init__(text)


class Interrupted(CosimError):
    """The run was stopped by a signal (Ctrl-C or SIGTERM); the log file is finished."""

    exit_code = 130

"""Exceptions of the design stage; each message names the quantity at fault and the fix.

The CLI maps them to exit codes: `DesignError` (bad input, infeasible specification, bad FMU,
an output that cannot be written) is exit code 2, `DesignRejected` (the independent
verification failed) is exit code 3.
"""

from __future__ import annotations


class DesignError(Exception):
    """Base class: a design request that cannot be honoured as given."""


class SpecificationError(DesignError):
    """An input is malformed: NaN or empty bounds, a box that misses the trajectory, ..."""


class InfeasibleSpecification(DesignError):
    """The LMIs have no solution for a specification; names it and the best value found that
    passes the independent verification (the largest decay rate, the smallest input bound)."""

    def __init__(self, specification: str, requested: float, best: float | None,
                 detail: str = "", best_is: str = "largest") -> None:
        self.specification = specification
        self.requested = requested
        self.best = best
        best_text = (f"the {best_is} value found that passes the independent verification "
                     f"is {best:.6g}" if best is not None
                     else "no value of it was found that passes the independent verification")
        message = f"infeasible specification {specification} = {requested:.6g}: {best_text}"
        super().__init__(message + (f" ({detail})" if detail else ""))


class NotCertified(DesignError):
    """Gain check: the given gains have no certificate, even at decay rate 0."""


class DesignRejected(DesignError):
    """The solver returned a certificate but the independent numpy verification rejected it."""

    def __init__(self, message: str, result: object = None) -> None:
        super().__init__(message)
        self.result = result  # the rejected DesignResult, for inspection


class OutputError(DesignError):
    """An output (the controller FMU, the record) cannot be written; names the file and why."""


class FmuError(DesignError):
    """The target file is missing, not an FMU, or not a controller FMU with gain parameters."""

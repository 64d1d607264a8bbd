"""Exceptions raised by the five-bar model; each message names the quantity and the fix."""


class ModelError(ValueError):
    """Base class of every error the model raises on bad input or a bad configuration."""


class InvalidParameter(ModelError):
    """A parameter is out of its physical range (non-positive length, NaN, ...)."""


class UnreachablePose(ModelError):
    """No assembly of the closed chain exists for the requested active angles or tip position."""


class SingularConfiguration(ModelError):
    """The mechanism is at (or too close to) a parallel singularity or the branch point."""

"""Exceptions of the robot layer; every message is one line naming the quantity and the fix."""

from __future__ import annotations


class RobotError(ValueError):
    """Base class of every error the robot layer raises on bad input or a bad configuration."""


class RobotFileError(RobotError):
    """The robot file is outside the supported MJCF subset (names file, element and line)."""


class AssemblyError(RobotError):
    """The closure Phi(q) = 0 has no solution near the guess (or none at all)."""


class SingularConfiguration(RobotError):
    """At (or too close to) a parallel singularity (Phi_p singular) or a serial one."""

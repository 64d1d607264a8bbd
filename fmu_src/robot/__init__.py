"""Any planar parallel robot as data: an MJCF file compiled into an immutable model, and free
functions over (model, q, ...) for its kinematics, dynamics, reduction and simulation
(docs/robots.md). The bottom layer: it imports nothing above it."""

from .errors import AssemblyError, RobotError, RobotFileError, SingularConfiguration
from .model import RobotModel, load_model, parameters, with_parameters

__all__ = ["AssemblyError", "RobotError", "RobotFileError", "RobotModel",
           "SingularConfiguration", "load_model", "parameters", "with_parameters"]

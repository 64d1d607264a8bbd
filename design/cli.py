"""`fivebar design`: design (or check) outer-loop gains, verify them, write them into the
controller FMU.

Exit codes: 0 done; 2 bad input, infeasible specification, bad FMU or an output that cannot
be written (message on stderr, naming the quantity and, for an infeasible specification, the
best value found that passes the independent verification); 3 the certificate was rejected
by the independent verification (nothing is written).
"""

# The command line, the top layer (docs/layers.md): the command itself is design/command.py;
# this entry point gives it the robust design's co-simulation at the vertices, which runs
# through the master (cosim/pipeline/robust_vertices.py), a layer the design stage does not
# import. The docstring above is the --help text.

from __future__ import annotations

import argparse
import sys

from .command import (
    EXIT_ERROR,
    EXIT_OK,
    EXIT_REJECTED,
    add_design_arguments,
    config_from_args,
    run_design,
    summary,
)
from .vertex_runs import RunVertices

__all__ = ["EXIT_ERROR", "EXIT_OK", "EXIT_REJECTED", "add_design_arguments",
           "config_from_args", "main", "run_design", "summary"]


def _vertex_runner() -> RunVertices:
    # the master is imported only by a run that co-simulates (a robust design), as before
    from cosim.pipeline.robust_vertices import vertex_runner

    return vertex_runner()


def _robot_vertex_runner(robot) -> RunVertices:
    # the same for a robot file: its FMUs found or built when the robust design asks
    from cosim.pipeline.robust_vertices import robot_vertex_runner

    return robot_vertex_runner(robot)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fivebar design", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_design_arguments(parser)
    return run_design(parser.parse_args(argv), _vertex_runner, _robot_vertex_runner)


if __name__ == "__main__":
    sys.exit(main())

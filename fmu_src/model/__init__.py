"""The five-bar model, written once: kinematics, dynamics, reference, control law.

This package is also bundled, renamed, into every FMU (see fmu_src/build.py), so it uses
only relative imports and depends on numpy and the standard library alone.
"""

"""The five-bar model, written once: kinematics (the closed form), its dynamics generated from
fmu_src/robots/fivebar.xml (generated_torque.py, generated_plant.py), reference, control law.

This package is also bundled, renamed, into every FMU (see fmu_src/build.py), so it uses
only relative imports and depends on numpy and the standard library alone.
"""

"""Native (C) FMUs of the same plant and controller: no Python at run time (issue 9).

c/ holds the C sources (model mirror, integrator, FMI glue); description.py derives the
native modelDescription.xml and the generated C headers from the pythonfmu FMU's; build.py
compiles and packs the FMUs.
"""

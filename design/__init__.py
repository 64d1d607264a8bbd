"""LMI design of the outer-loop gains (paper Theorem 1) and their independent verification.

Entry points: `design.api.design(DesignConfig) -> DesignResult` (also gain checking, via
`DesignConfig.check_gains` or `design.check_gains.check_gains`),
`design.certificate.check_certificate` for a given certificate, `design.cli` for
`fivebar design`, `design.fmu_writer.write_gains` for the controller FMU.

Modules: config (the request), restrictions (eqs. 10-13 as data), theorem1 (eqs. 14-15,
Remarks 1-2), lyapunov (the sound alternative with a full Lyapunov matrix), solving (timed
solves, bisection), verify (numpy checks), record (JSON), output (checked, atomic writes),
fmu_writer, check_gains, certificate, command (`fivebar design`'s run), cli (its entry
point), robust*, uncertainty, vertex_runs (what --method robust asks of the co-simulation,
which it is given: `design(config, vertex_runner=...)`; nothing here but cli imports the
master, docs/layers.md).
Nothing here imports cvxpy at package import: `import design` stays cheap.
"""

"""The co-simulation master: scenario, stepping algorithm, observers; pipeline/ (above the
design stage and the master: the build-and-design cache, the robust design's vertex runs) and
the CLI (docs/layers.md)."""

"""The co-simulation master: scenario, stepping algorithm, observers, CLI."""

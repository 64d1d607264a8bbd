"""Observers of a co-simulation run: they read values, never write them."""

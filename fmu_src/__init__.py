"""Model code and FMU slaves of the five-bar co-simulation units."""

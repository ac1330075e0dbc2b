"""Experiments: sweeps over the report's grid, figures and tables, and the offline bound."""

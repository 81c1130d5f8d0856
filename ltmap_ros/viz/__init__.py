"""Pictures of maps and runs (matplotlib, Agg); modules import matplotlib only when they draw."""

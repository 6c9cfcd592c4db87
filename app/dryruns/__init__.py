"""Dry runs: virtual subjects who run a whole session on the simulation, answers included."""

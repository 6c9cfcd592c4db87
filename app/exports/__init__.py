"""Exports and imports of an experiment's data: long/wide CSV, JSON, signals, BIDS, legacy import."""

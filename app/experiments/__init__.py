"""Experiments: a named protocol with a lifecycle (draft → active → closed)."""

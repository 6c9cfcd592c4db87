"""Sessions (a subject's run through an experiment's schedule) and their trials."""

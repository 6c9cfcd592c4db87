"""What the experimenter's dashboard shows: read models of experiments' sessions and of the
session runner, composed from the sessions, responses and tablet services."""

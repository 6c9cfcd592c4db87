"""Subjects: pseudonymous participants (a code, demographics, consent)."""

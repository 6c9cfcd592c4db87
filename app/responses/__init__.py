"""Responses: the subject's answers to a trial's instruments, stored exactly once per key."""

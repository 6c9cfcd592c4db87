"""Accounts: users, password login with server-side sessions, CSRF, personal API tokens."""

"""Authentication of every request: who is calling (a user's cookie or API token, or a paired
tablet's device cookie), CSRF on cookie writes, and the role and page-login dependencies.

Above `app.accounts` (users, login sessions, tokens) and `app.tablet` (paired devices),
whose credentials it resolves; every router and page depends on it.
"""

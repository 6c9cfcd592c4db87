"""The browser side of the server: templates, static files, page auth and HTML errors.

Each domain's pages live beside its JSON API (``app/<domain>/pages.py``): a second thin
router over the same services, included by the route index (`app.routes`). This package
holds what they share.
"""

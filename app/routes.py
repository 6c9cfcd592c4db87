"""The route index: every router of the app, each under a comment naming its path prefix.

A URL's handler is in the package named on its line; that package's service holds the
rules. JSON routers are ``router.py``, HTML pages ``pages.py``.
"""

from __future__ import annotations

from app import meta
from app.accounts import pages as accounts_pages
from app.accounts import router as accounts_api
from app.deps import make_router
from app.dryruns import router as dryruns_api
from app.experiments import pages as experiments_pages
from app.experiments import router as experiments_api
from app.exports import router as exports_api
from app.power import pages as power_pages
from app.power import router as power_api
from app.reports import pages as reports_pages
from app.reports import router as reports_api
from app.responses import router as responses_api
from app.sessions import pages as sessions_pages
from app.sessions import router as sessions_api
from app.subjects import pages as subjects_pages
from app.subjects import router as subjects_api
from app.tablet import pages as tablet_pages
from app.tablet import router as tablet_api

router = make_router()

# /healthz
router.include_router(meta.router)

# --- JSON API, /api/v1 ---------------------------------------------------------------
# /api/v1/auth (login, logout, me, password, sessions[/{id}])
router.include_router(accounts_api.router)
# /api/v1/tokens
router.include_router(accounts_api.tokens_router)
# /api/v1/users[/{id}[/password]]
router.include_router(accounts_api.users_router)
# /api/v1/presets, /api/v1/experiments, /api/v1/experiments/{id}[/protocol|/members[/{user_id}]],
# /api/v1/protocols/validate
router.include_router(experiments_api.router)
# /api/v1/subjects
router.include_router(subjects_api.router)
# /api/v1/experiments/{id}/sessions, /api/v1/sessions/{id}[/abandon|/pause|/resume],
# /api/v1/trials/{id}[/run|/rerun] (a trial belongs to its session)
router.include_router(sessions_api.router)
# /api/v1/trials/{id}/responses
router.include_router(responses_api.router)
# /api/v1/experiments/{id}/dry-runs
router.include_router(dryruns_api.router)
# /api/v1/sessions/{id}/pairing, /api/v1/sessions/{id}/tablet
router.include_router(tablet_api.router)
# /api/v1/experiments/{id}/export
router.include_router(exports_api.router)
# /api/v1/experiments/{id}/analysis
router.include_router(reports_api.router)
# /api/v1/experiments/{id}/power[/cancel]
router.include_router(power_api.router)

# --- the subject tablet ----------------------------------------------------------------
# /tablet/api/state, /tablet/api/answers, /tablet/api/undo
router.include_router(tablet_api.tablet_api)
# /pair (a code, or a pairing link's confirmed token), /tablet, /sessions/{id}/pairing[/{pairing_id}]
router.include_router(tablet_pages.router)

# --- the experimenter's dashboard (HTML) -----------------------------------------------
# /login, /logout
router.include_router(accounts_pages.router)
# /, /experiments/new, /experiments/{id}, /experiments/{id}/sessions, /experiments/{id}/dry-run,
# /experiments/{id}/members[/{user_id}/remove]
router.include_router(experiments_pages.router)
# /subjects, /subjects/{id}
router.include_router(subjects_pages.router)
# /sessions/{id}, /sessions/{id}/trials/{trial_id}/run|rerun|trace, pause, resume, abandon, dry-run
router.include_router(sessions_pages.router)
# /experiments/{id}/report
router.include_router(reports_pages.router)
# /experiments/{id}/power[/cancel]
router.include_router(power_pages.router)

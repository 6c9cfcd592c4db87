"""Every ORM model, imported in one place so the metadata (and Alembic) sees them all."""

from app.accounts.models import *  # noqa: F401,F403
from app.audit.models import AuditEvent  # noqa: F401
from app.db import Base  # noqa: F401
from app.experiments.models import Experiment, ExperimentMember  # noqa: F401
from app.exports.models import ImportStaging  # noqa: F401
from app.power.models import PowerRun  # noqa: F401
from app.responses.models import Response  # noqa: F401
from app.sessions.models import ExperimentSession, ForceCalibration, Trial  # noqa: F401
from app.subjects.models import Subject  # noqa: F401
from app.tablet.models import PairingToken, TabletDevice  # noqa: F401

metadata = Base.metadata

"""Every table of the service, imported in one place so ``Base.metadata`` is complete.

Alembic's env and the tests import this module; code elsewhere imports models from their domain
package (``roadload_service.datasets.models`` and so on).
"""

from roadload_service.api.models import IdempotencyKey, RateBucket
from roadload_service.audit.models import AuditEntry
from roadload_service.auth.models import ApiKey, EventStream, KeyScope, RevokedToken, Role, User
from roadload_service.campaigns.models import (
    Campaign,
    CampaignChunk,
    CampaignTask,
    CampaignTaskKind,
    Comparison,
)
from roadload_service.datasets.models import (
    DatasetImmutableError,
    DatasetVersion,
    Region,
    RoadTypeStatsRow,
    UsageRow,
)
from roadload_service.db import Base
from roadload_service.estimations.models import Estimation
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.measurements.models import Measurement
from roadload_service.schedules.models import Schedule
from roadload_service.studies.models import Study
from roadload_service.vehicles.models import Vehicle

metadata = Base.metadata

__all__ = [
    "ApiKey",
    "AuditEntry",
    "Base",
    "Campaign",
    "CampaignChunk",
    "CampaignTask",
    "CampaignTaskKind",
    "Comparison",
    "DatasetImmutableError",
    "DatasetVersion",
    "Estimation",
    "EventStream",
    "IdempotencyKey",
    "Job",
    "JobKind",
    "JobStatus",
    "KeyScope",
    "Measurement",
    "RateBucket",
    "Region",
    "RevokedToken",
    "RoadTypeStatsRow",
    "Role",
    "Schedule",
    "Study",
    "UsageRow",
    "User",
    "Vehicle",
    "metadata",
]

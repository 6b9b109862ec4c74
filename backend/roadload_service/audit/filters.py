"""The audit log's filters: read from the query string by the view, applied by the service."""

# No ``from __future__ import annotations``: FastAPI reads the dataclass's ``__init__``
# annotations as query parameters, and a class has no module globals to resolve strings in.
from dataclasses import dataclass
from datetime import datetime
from typing import Annotated

from fastapi import Query

from roadload_service.api.text import NulFreeStr


@dataclass(frozen=True)
class AuditFilters:
    """Which entries to list: each filter given narrows them; ``since``/``until`` bound ``at``.

    ``since`` is inclusive and ``until`` exclusive; both must carry a time zone (the view
    checks, as a naive time would be read in the server's zone).
    """

    actor_id: Annotated[int | None, Query()] = None
    object_type: Annotated[NulFreeStr | None, Query(max_length=64)] = None
    object_id: Annotated[int | None, Query()] = None
    action: Annotated[NulFreeStr | None, Query(max_length=64)] = None
    since: Annotated[datetime | None, Query(description="Inclusive, ISO 8601 with zone.")] = None
    until: Annotated[datetime | None, Query(description="Exclusive, ISO 8601 with zone.")] = None

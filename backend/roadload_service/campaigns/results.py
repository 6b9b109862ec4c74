"""The read side of campaigns: listing, describing, deleting, results, drill-down and roads.

`roadload_service.campaigns.service` creates and runs campaigns; this module answers questions
about them for the API. Every function raises the service's errors
(`CampaignNotFoundError` → 404, `CampaignInputError` → 422, `CampaignStateError` → 409), which
the views map to problems.

The result files themselves (summary, lazy per-customer arrays) are read by
`roadload_service.campaigns.result_files`; pages of virtual customers and their CSV by
`roadload_service.campaigns.customers`.
"""

from __future__ import annotations

import csv
import io
import logging
import shutil
from collections.abc import Hashable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload import (
    SITUATIONS,
    CampaignSettings,
    iter_opencrg,
    iter_profile_csv,
    regenerate_road,
)
from roadload_service.campaigns import references
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.result_files import (
    check_criterion,
    forget_directory,
    result_document,
)
from roadload_service.campaigns.service import (
    CampaignInputError,
    CampaignNotFoundError,
    CampaignStateError,
)
from roadload_service.campaigns.status import campaign_status, campaign_statuses
from roadload_service.campaigns.storage import campaign_dir
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import load_version
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job, JobStatus
from roadload_service.settings import Settings

log = logging.getLogger(__name__)

_K = TypeVar("_K", bound=Hashable)
_V = TypeVar("_V")

ROAD_FORMATS = ("csv", "crg")
SIMULATION_ORDERS = ("severity", "index")


def get_campaign(session: Session, campaign_id: int) -> Campaign:
    """Return campaign ``campaign_id``.

    Raises
    ------
    CampaignNotFoundError
        No such campaign.
    """
    campaign = session.get(Campaign, campaign_id)
    if campaign is None:
        raise CampaignNotFoundError(f"no campaign {campaign_id}")
    return campaign


def describe(session: Session, campaign: Campaign) -> dict[str, Any]:
    """Return a campaign's inputs and status, the members of ``CampaignOut``."""
    version = session.get(DatasetVersion, campaign.dataset_version_id)
    if version is None:  # RESTRICT forbids it; a readable error beats an AttributeError
        raise CampaignStateError(f"campaign {campaign.id}: its dataset version is gone")
    return _describe(campaign, version, version.region, campaign_status(session, campaign.id))


def _describe(
    campaign: Campaign, version: DatasetVersion, region: Region, status: dict[str, Any]
) -> dict[str, Any]:
    return {
        "id": campaign.id,
        "name": campaign.name,
        "owner_id": campaign.owner_id,
        "owner_name": campaign.owner_name,
        "status": status["status"],
        "progress": status["progress"],
        "eta_s": status["eta_s"],
        "error": status["error"],
        "cancel_requested": status["cancel_requested"],
        "chunks_done": status["chunks_done"],
        "chunks_total": status["chunks_total"],
        "region": region.name,
        "region_id": version.region_id,
        "dataset_version_id": version.id,
        "dataset_version_number": version.number,
        "vehicle_id": campaign.vehicle_id,
        "vehicle": dict(campaign.vehicle_snapshot),
        "vehicle_overrides": dict(campaign.vehicle_overrides),
        "settings": dict(campaign.settings),
        "seed": int(campaign.seed),
        "parent_id": campaign.parent_id,
        "created_at": campaign.created_at,
        "started_at": status["started_at"],
        "finished_at": status["finished_at"],
    }


def list_campaigns(
    session: Session,
    *,
    limit: int,
    offset: int,
    status: str | None = None,
    region: str | None = None,
    owner_id: int | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Return a page of campaigns (newest first) as `describe` dicts, and the total count.

    Four queries whatever the page size: the count, the page with its jobs, versions and
    regions, and the chunk states behind the progress (`service.campaign_statuses`).
    """
    query = (
        select(Campaign, Job, DatasetVersion, Region)
        .join(Job, Job.id == Campaign.job_id)
        .join(DatasetVersion, DatasetVersion.id == Campaign.dataset_version_id)
        .join(Region, Region.id == DatasetVersion.region_id)
    )
    if status is not None:
        query = query.where(Job.status == status)
    if owner_id is not None:
        query = query.where(Campaign.owner_id == owner_id)
    if region is not None:
        query = query.where(Region.name == region)
    total = int(session.scalar(select(func.count()).select_from(query.subquery())) or 0)
    rows = session.execute(
        query.order_by(Campaign.created_at.desc(), Campaign.id.desc()).limit(limit).offset(offset)
    ).all()
    statuses = campaign_statuses(session, [(c, job) for c, job, _, _ in rows])
    return [_describe(c, v, r, statuses[c.id]) for c, _, v, r in rows], total


def delete_campaign(session: Session, settings: Settings, campaign_id: int) -> None:
    """Delete a finished campaign, its job, chunks, tasks and files.

    The owner's comparisons that take it as their reference go with it (``ON DELETE
    CASCADE``); variants keep their results and lose their parent link.

    Raises
    ------
    CampaignNotFoundError
        No such campaign.
    CampaignStateError
        It is queued or running: its workers would write into a campaign that is gone; or
        another user's comparison uses it (`references.deletion_refusal` names them).
    """
    campaign = get_campaign(session, campaign_id)
    jobs.delete_subject(
        session,
        campaign,
        f"campaign {campaign_id}",
        CampaignStateError,
        refusal=references.deletion_refusal(session, campaign),
    )
    # Files last: a failed commit must not leave a row whose files are gone.
    directory = settings.data_dir / campaign_dir(campaign_id)
    shutil.rmtree(directory, ignore_errors=True)
    # A mapped sidecar would otherwise hold the deleted file's disk space until evicted.
    forget_directory(directory)


def roads_per_situation(doc: dict[str, Any]) -> int:
    """Return k, the roads each simulated customer drove per situation, of a result document.

    A result written before the setting existed (schema 1, or schema 2 without the key) drove
    one road per situation: its draws are N × 15.
    """
    return int(doc["settings"].get("roads_per_situation", 1))


def simulations_csv(doc: dict[str, Any]) -> str:
    """Return one row per simulated profile: its draws and damage per criterion.

    With one road per situation (k = 1) a row is a pair (s, j) and the columns are ``s,
    situation, road_type, payload, s0_m3, theta, speed_kmh, damage_<criterion>...``. With
    ``roads_per_situation`` k > 1 a row is a road (s, j, road), ordered by s, j, then road,
    and a ``road`` column (0..k−1) follows ``situation``: ``s0_m3`` and ``theta`` are that
    road's draws, while ``speed_kmh`` (one mean speed per situation) and the ``damage_*``
    columns (the situation's damage, the sum over its k roads; the damage of a single road is
    not stored) repeat on the situation's k rows.
    """
    criteria = list(doc["settings"]["criteria"])
    draws = doc["draws"]
    k = roads_per_situation(doc)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(
        [
            "s",
            "situation",
            *(["road"] if k > 1 else []),
            "road_type",
            "payload",
            "s0_m3",
            "theta",
            "speed_kmh",
            *(f"damage_{c}" for c in criteria),
        ]
    )
    for s, row in enumerate(draws["S0"]):
        for j, sit in enumerate(SITUATIONS):
            shared = [
                repr(float(draws["speed_kmh"][s][j])),
                *(repr(float(doc["simulations"][c][s][j])) for c in criteria),
            ]
            if k == 1:
                s0 = repr(float(row[j]))
                theta = repr(float(draws["theta"][s][j]))
                writer.writerow([s, j, sit.road_type, sit.payload, s0, theta, *shared])
                continue
            for r in range(k):
                s0 = repr(float(row[j][r]))
                theta = repr(float(draws["theta"][s][j][r]))
                writer.writerow([s, j, r, sit.road_type, sit.payload, s0, theta, *shared])
    return out.getvalue()


def rank_simulations(
    doc: dict[str, Any], criterion: str | None, order: str, limit: int
) -> tuple[str, int, list[dict[str, Any]]]:
    """Rank the simulated profiles by damage of one criterion.

    Parameters
    ----------
    doc : dict
        A result.json document.
    criterion : str or None
        Default: the result's first criterion.
    order : {"severity", "index"}
        Most damaging first, or by (s, j).
    limit : int
        At most this many rows.

    Returns
    -------
    criterion : str
    total : int
        N × 15.
    items : list of dict
        The members of ``SimulationOut``. With ``roads_per_situation`` k > 1 a profile (s, j)
        is the situation's k roads, whose damages are summed: ``s0_m3`` and ``theta`` are then
        road 0's draws (the road the drill-down's download gives without a ``road``
        parameter) and ``roads`` lists every road's ``{road, s0_m3, theta}``; with k = 1 the
        item has no ``roads`` member.

    Raises
    ------
    CampaignInputError
        Unknown criterion or order.
    """
    criterion = check_criterion(doc, criterion)
    if order not in SIMULATION_ORDERS:
        raise CampaignInputError(f"order must be one of {', '.join(SIMULATION_ORDERS)}")
    damage = np.asarray(doc["simulations"][criterion], dtype=np.float64)
    flat = damage.ravel()
    # Stable sort on the negated damage: ties keep (s, j) order, so pages are reproducible.
    ranking = np.argsort(-flat, kind="stable") if order == "severity" else np.arange(flat.size)
    draws = doc["draws"]
    roads = roads_per_situation(doc)
    items = []
    for index in ranking[:limit]:
        s, j = divmod(int(index), len(SITUATIONS))
        item: dict[str, Any] = {
            "s": s,
            "situation": j,
            "road_type": SITUATIONS[j].road_type,
            "payload": SITUATIONS[j].payload,
            "speed_kmh": float(draws["speed_kmh"][s][j]),
            "damage": float(flat[index]),
        }
        if roads == 1:
            item["s0_m3"] = float(draws["S0"][s][j])
            item["theta"] = float(draws["theta"][s][j])
        else:
            per_road = [
                {
                    "road": r,
                    "s0_m3": float(draws["S0"][s][j][r]),
                    "theta": float(draws["theta"][s][j][r]),
                }
                for r in range(roads)
            ]
            item["s0_m3"], item["theta"] = per_road[0]["s0_m3"], per_road[0]["theta"]
            item["roads"] = per_road
        items.append(item)
    return criterion, int(flat.size), items


@dataclass(frozen=True)
class RoadFile:
    """A regenerated road profile as a downloadable file.

    ``chunks`` makes the file's text as it is iterated (`roadload.iter_profile_csv`,
    `roadload.iter_opencrg`): a long profile is sent a chunk at a time, never held whole as
    text. Only the heights array is in memory, bounded by ``max_profile_samples``.
    """

    filename: str
    media_type: str
    chunks: Iterator[str]
    s0_m3: float
    theta: float
    speed_kmh: float


def road_file(
    session: Session,
    settings: Settings,
    campaign: Campaign,
    s: int,
    j: int,
    fmt: str,
    road: int = 0,
) -> RoadFile:
    """Regenerate road ``road`` that simulated customer ``s`` drove in situation ``j``.

    With ``roads_per_situation`` k > 1 the customer drove k roads of L / k each in the
    situation, numbered 0..k−1; the file name (``..._j{j}_r{road}_...``) and the OpenCRG
    comment then name the road. With k = 1 the only road is 0 and the file is named as it was
    before the setting existed.

    The profile is rebuilt from the campaign's own dataset version, settings and seed
    (`roadload.regenerate_road`), so it is the very profile the campaign simulated; nothing
    is stored.

    Only a succeeded campaign's roads are served: they are the drill-down of its result
    (`rank_simulations`, which needs the result too), and a cancelled or failed campaign may
    never have driven the one asked for. (The view refuses, before calling this, a campaign
    whose profiles are longer than ``max_profile_samples``: submitted before that limit, or
    above a lowered one.)

    Raises
    ------
    CampaignNotFoundError
        ``s``, ``j`` or ``road`` out of range (there is no such profile).
    CampaignInputError
        Unknown format.
    CampaignStateError
        The campaign has not succeeded.
    """
    if fmt not in ROAD_FORMATS:
        raise CampaignInputError(f"format must be one of {', '.join(ROAD_FORMATS)}")
    job = session.get(Job, campaign.job_id) if campaign.job_id is not None else None
    if job is None or job.status != JobStatus.SUCCEEDED.value or campaign.result_path is None:
        status = job.status if job is not None else "unknown"
        raise CampaignStateError(
            f"campaign {campaign.id} is {status}; its roads can be downloaded once it has "
            "succeeded (they are the drill-down of its result)"
        )
    config = CampaignSettings.from_dict(campaign.settings)
    n = config.simulations_per_situation
    if not 0 <= s < n:
        raise CampaignNotFoundError(f"campaign {campaign.id} has simulated customers 0..{n - 1}")
    if not 0 <= j < len(SITUATIONS):
        raise CampaignNotFoundError(f"situations are 0..{len(SITUATIONS) - 1}")
    k = config.roads_per_situation
    if not 0 <= road < k:
        raise CampaignNotFoundError(
            f"campaign {campaign.id} has roads 0..{k - 1} per situation "
            f"(roads_per_situation {k}), not road {road}"
        )
    version = session.get(DatasetVersion, campaign.dataset_version_id)
    if version is None:
        raise CampaignStateError(f"campaign {campaign.id}: its dataset version is gone")
    dataset = load_version(version, settings.data_dir)
    # A result of the schema-1 release (no random_streams member) drew its roads from the
    # streams of that release: rebuilt with those, it is still the very road it simulated.
    streams = int(result_document(settings, campaign).get("random_streams", 1))
    s0, theta, speed, profile = regenerate_road(
        dataset, config, int(campaign.seed), s, j, road=road, streams=streams
    )
    sit = SITUATIONS[j]
    # k = 1 keeps the names and comments of before the setting: its one road needs no number.
    road_tag = f"r{road}_" if k > 1 else ""
    road_note = f", road {road} of {k} ({profile.length_m:g} m)" if k > 1 else ""
    stem = f"campaign{campaign.id}_s{s}_j{j}_{road_tag}{sit.road_type}"
    if fmt == "csv":
        chunks = iter_profile_csv(profile.heights, profile.spatial_step_m)
        return RoadFile(f"{stem}.csv", "text/csv", chunks, s0, theta, speed)
    comment = (
        f"roadload campaign {campaign.id}, simulated customer {s}, situation {j} "
        f"({sit.road_type}, payload {sit.payload}){road_note}: S0 {s0:.6g} m3, theta {theta:.6g}, "
        f"speed {speed:.6g} km/h, seed {int(campaign.seed)}"
    )
    chunks = iter_opencrg(profile.heights, profile.spatial_step_m, comment=comment)
    return RoadFile(f"{stem}.crg", "text/plain", chunks, s0, theta, speed)

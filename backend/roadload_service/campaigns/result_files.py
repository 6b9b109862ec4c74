"""A campaign's result files, read for the API at any M: a cached summary, lazy per-customer arrays.

Results stay quick at any M (up to `Settings.max_virtual_customers`, 10⁶ by default): a
result's summary (everything but its per-customer arrays) is parsed once and cached
(`ResultDocument`); the per-customer arrays (`PopulationArrays`) are memory-mapped from the
``result.json.customers.bin`` sidecar above 100 000 customers (nothing read until used), or
kept as numpy arrays from the one parse of an inline result.json. Every cache is keyed on the
result file's identity (path, mtime, size).
"""

from __future__ import annotations

import logging
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np
import numpy.typing as npt
import orjson
from sqlalchemy.orm import Session

from roadload import (
    SITUATIONS,
    CampaignResult,
    RangeMeanMatrix,
    ResultError,
    customer_range_mean,
)
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.service import (
    CampaignInputError,
    CampaignNotFoundError,
    CampaignStateError,
)
from roadload_service.jobs.models import Job
from roadload_service.settings import Settings

log = logging.getLogger(__name__)

_K = TypeVar("_K", bound=Hashable)
_V = TypeVar("_V")


def _result_path(settings: Settings, campaign: Campaign) -> Path:
    if campaign.result_path is None:
        session = Session.object_session(campaign)
        job = None
        if session is not None and campaign.job_id is not None:
            job = session.get(Job, campaign.job_id)
        status = job.status if job is not None else "unknown"
        raise CampaignStateError(
            f"campaign {campaign.id} has no result yet (status {status}); results exist once it "
            "has succeeded"
        )
    return settings.data_dir / campaign.result_path


class _Cache(Generic[_K, _V]):
    """A small thread-safe LRU cache (the API answers from a thread pool).

    A value is made outside the lock: two threads missing the same key at once may both make
    it, which costs time but never a wrong answer (the values are pure functions of the key).
    """

    def __init__(self, maxsize: int) -> None:
        self._maxsize = maxsize
        self._data: OrderedDict[_K, _V] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: _K, make: Callable[[], _V]) -> _V:
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                return self._data[key]
        value = make()
        self.put(key, value)
        return value

    def put(self, key: _K, value: _V) -> None:
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > self._maxsize:
                self._data.popitem(last=False)

    def forget(self, keep: Callable[[_K], bool]) -> None:
        with self._lock:
            for key in [k for k in self._data if not keep(k)]:
                del self._data[key]

    def clear(self) -> None:
        with self._lock:
            self._data.clear()


# A result file's identity: its path, mtime and size. SQLite may reuse the id (and so the
# path) of a deleted campaign, and a cached result must never outlive its file.
FileKey = tuple[str, int, int]

CUSTOMER_KEYS = (
    "customers",
    "customer_simulation",
    "customer_assignment",
    "customer_usage_percent",
)
"""The per-customer members of result.json: inline up to 100 000 customers, else in the
binary sidecar its ``customer_arrays`` member describes."""


@dataclass(frozen=True)
class PopulationArrays:
    """The per-customer arrays of a result, memory-mapped from its sidecar or parsed inline.

    Attributes
    ----------
    damage : dict of str to numpy.ndarray, shape (M,)
        Damage of every virtual customer at the target mileage, per criterion.
    simulation : numpy.ndarray of int64, shape (M,)
        s_c, the simulated customer each virtual customer drives.
    assignment : numpy.ndarray, shape (M,)
        The uniforms behind s_c (`roadload.PopulationDraws.assignment`).
    usage_percent : numpy.ndarray, shape (M, 15)
        Each customer's usage of the 15 life situations, %.
    """

    damage: dict[str, npt.NDArray[np.float64]]
    simulation: npt.NDArray[np.int64]
    assignment: npt.NDArray[Any]
    usage_percent: npt.NDArray[np.float64]

    @property
    def size(self) -> int:
        """M, the number of virtual customers."""
        return int(self.simulation.shape[0])

    def member(self, key: str) -> Any:
        """Return result.json member ``key`` (one of `CUSTOMER_KEYS`) as arrays."""
        if key == "customers":
            return dict(self.damage)
        if key == "customer_simulation":
            return self.simulation
        if key == "customer_assignment":
            return self.assignment
        return self.usage_percent


class ResultDocument(dict[str, Any]):
    """A result.json document whose per-customer members are fetched on first use.

    The dict holds every member but `CUSTOMER_KEYS` (a few hundred kB whatever M is);
    ``doc["customers"]`` and the other per-customer members come from `PopulationArrays`
    (numpy arrays, not lists) through their own cache, so a cached summary never pins a
    population in memory. ``in`` knows them; iteration, ``len`` and ``get`` do not (they see
    the summary only).
    """

    def __init__(self, summary: dict[str, Any], arrays: Callable[[], PopulationArrays]) -> None:
        super().__init__(summary)
        self._arrays = arrays

    def __missing__(self, key: str) -> Any:
        if key in CUSTOMER_KEYS:
            return self._arrays().member(key)
        raise KeyError(key)

    def __contains__(self, key: object) -> bool:
        return key in CUSTOMER_KEYS or super().__contains__(key)

    def customer_arrays(self) -> PopulationArrays:
        """Return the per-customer arrays (memory-mapped or parsed once, then cached)."""
        return self._arrays()


_SUMMARIES: _Cache[FileKey, ResultDocument] = _Cache(64)
_ARRAYS: _Cache[FileKey, PopulationArrays] = _Cache(8)
_RESULTS: _Cache[FileKey, CampaignResult] = _Cache(4)
RANKINGS: _Cache[tuple[FileKey, str], npt.NDArray[np.int64]] = _Cache(8)
# A range × mean matrix is a few hundred cells: 16 of them are nothing to keep.
_MATRICES: _Cache[tuple[FileKey, int, str], RangeMeanMatrix] = _Cache(16)


def clear_caches() -> None:
    """Forget every cached result (tests; the caches are keyed on file identity anyway)."""
    for cache in (_SUMMARIES, _ARRAYS, _RESULTS, RANKINGS):
        cache.clear()


def forget_directory(directory: Path) -> None:
    """Drop the cached results of files under ``directory`` (a deleted campaign's)."""
    prefix = str(directory) + os.sep
    _SUMMARIES.forget(lambda k: not k[0].startswith(prefix))
    _ARRAYS.forget(lambda k: not k[0].startswith(prefix))
    _RESULTS.forget(lambda k: not k[0].startswith(prefix))
    RANKINGS.forget(lambda k: not k[0][0].startswith(prefix))
    _MATRICES.forget(lambda k: not k[0][0].startswith(prefix))


def _damaged(path: Path, what: str) -> CampaignStateError:
    # The core's messages name files by their full path: the API's client sees names only.
    what = what.replace(str(path.parent) + os.sep, "")
    return CampaignStateError(f"campaign {path.parent.name}: damaged result file ({what})")


def _inline_arrays(path: Path, doc: dict[str, Any]) -> PopulationArrays:
    """Take the per-customer members out of a parsed document (they leave ``doc``)."""
    try:
        members = {key: doc.pop(key) for key in CUSTOMER_KEYS}
        criteria = list(doc["settings"]["criteria"])
        damage = {c: np.asarray(members["customers"][c], dtype=np.float64) for c in criteria}
    except KeyError as exc:
        raise _damaged(path, f"no member {exc.args[0]!r}") from None
    usage = np.asarray(members["customer_usage_percent"], dtype=np.float64)
    arrays = PopulationArrays(
        damage=damage,
        simulation=np.asarray(members["customer_simulation"], dtype=np.int64),
        assignment=np.asarray(members["customer_assignment"]),
        usage_percent=usage.reshape(-1, len(SITUATIONS)),
    )
    _check_sizes(path, arrays)
    return arrays


def _check_sizes(path: Path, arrays: PopulationArrays) -> None:
    m = arrays.size
    sizes = {len(d) for d in arrays.damage.values()}
    sizes |= {len(arrays.assignment), arrays.usage_percent.shape[0]}
    if sizes != {m}:
        raise _damaged(path, f"per-customer arrays of lengths {sorted(sizes | {m})}")


def sidecar_path(
    result_path: Path, doc: dict[str, Any], member: str = "customer_arrays"
) -> Path | None:
    """Return a binary sidecar of result.json ``result_path``, or None when it has none.

    ``member`` is the result.json key describing it: ``customer_arrays`` (the per-customer
    arrays above 100 000 customers) or ``spectra`` (the range spectra of every profile).

    Raises
    ------
    CampaignStateError
        The member names a file outside the result's directory.
    """
    spec = doc.get(member)
    if spec is None:
        return None
    name = str(spec.get("file", "")) if isinstance(spec, dict) else ""
    # A plain file name next to result.json: the document must not point anywhere else.
    if not name or Path(name).name != name or name in {".", ".."}:
        raise _damaged(result_path, f"sidecar name {name!r}")
    return result_path.parent / name


def _mapped_result(path: Path, doc: dict[str, Any]) -> CampaignResult:
    """Build the result of a sidecar document: the core maps the sidecar (nothing read yet)."""
    try:
        return CampaignResult.from_dict(doc, base_dir=path.parent)
    except ResultError as exc:
        raise _damaged(path, str(exc)) from None


def _read_document(path: Path) -> tuple[dict[str, Any], PopulationArrays | None]:
    """Parse result.json: its summary, and its inline arrays (None for a sidecar result)."""
    try:
        doc = orjson.loads(path.read_bytes())
    except FileNotFoundError:
        missing = f"campaign {path.parent.name}: its result file is missing"
        raise CampaignStateError(missing) from None
    except orjson.JSONDecodeError as exc:
        raise _damaged(path, str(exc)) from None
    if not isinstance(doc, dict):
        raise _damaged(path, "not a JSON object")
    if "customer_arrays" in doc:
        return doc, None
    return doc, _inline_arrays(path, doc)


def range_mean(
    settings: Settings, campaign: Campaign, customer: int, criterion: str
) -> RangeMeanMatrix:
    """Return `roadload.customer_range_mean` of a campaign's customer, cached.

    A matrix rebuilds the customer's roads (about a second at 20 km profiles): the heatmap and
    its CSV, asked one after the other, pay it once. Keyed by the result file's identity, so
    a matrix never outlives its file.
    """
    _, key = file_key(settings, campaign)
    result = campaign_result(settings, campaign)
    return _MATRICES.get(
        (key, customer, criterion), lambda: customer_range_mean(result, customer, criterion)
    )


def file_key(settings: Settings, campaign: Campaign) -> tuple[Path, FileKey]:
    """Return the campaign's result path and its identity (the key of every cache).

    Raises
    ------
    CampaignStateError
        The campaign has not succeeded, or its result file is missing.
    """
    path = _result_path(settings, campaign)
    try:
        stat = path.stat()
    except FileNotFoundError:
        raise CampaignStateError(f"campaign {campaign.id}: its result file is missing") from None
    return path, (str(path), stat.st_mtime_ns, stat.st_size)


def _arrays_of(path: Path, key: FileKey) -> PopulationArrays:
    def make() -> PopulationArrays:
        doc = document(path, key)
        if "customer_arrays" in doc:
            result = _RESULTS.get(key, lambda: _mapped_result(path, doc))
            arrays = PopulationArrays(
                damage=dict(result.customers),
                simulation=result.customer_simulation,
                assignment=result.population.assignment,
                usage_percent=result.customer_usage_percent,
            )
            _check_sizes(path, arrays)
            return arrays
        # Inline, and evicted since the summary was parsed: parse the file whole again.
        inline = _read_document(path)[1]
        assert inline is not None  # the same file (its identity is the key): still inline
        return inline

    return _ARRAYS.get(key, make)


def document(path: Path, key: FileKey) -> ResultDocument:
    """Return the cached `ResultDocument` of result file ``path`` with identity ``key``."""

    def make() -> ResultDocument:
        doc, inline = _read_document(path)
        if inline is not None:
            # Parsing the summary parsed the arrays too (JSON has no skipping): keep them.
            _ARRAYS.put(key, inline)
        return ResultDocument(doc, lambda: _arrays_of(path, key))

    return _SUMMARIES.get(key, make)


def result_bytes(settings: Settings, campaign: Campaign) -> bytes:
    """Return the campaign's result.json as stored (the CLI's document), byte for byte.

    Above 100 000 customers the per-customer arrays are not in it but in its sidecar
    (`result_sidecar`), so the file stays small whatever M is.

    Raises
    ------
    CampaignStateError
        The campaign has not succeeded.
    """
    path = _result_path(settings, campaign)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise CampaignStateError(f"campaign {campaign.id}: its result file is missing") from None


def result_sidecar(settings: Settings, campaign: Campaign) -> Path:
    """Return the path of the campaign's ``result.json.customers.bin``.

    Raises
    ------
    CampaignStateError
        The campaign has not succeeded, or its result file is damaged.
    CampaignNotFoundError
        Its result keeps the per-customer arrays inline (M ≤ 100 000): there is no sidecar.
    """
    path, key = file_key(settings, campaign)
    file = sidecar_path(path, document(path, key))
    if file is None or not file.is_file():
        raise CampaignNotFoundError(
            f"campaign {campaign.id}'s result keeps its per-customer arrays inline in "
            "result.json; it has no sidecar"
        )
    return file


def spectra_sidecar(settings: Settings, campaign: Campaign) -> Path:
    """Return the path of the campaign's ``result.json.spectra.bin``.

    Raises
    ------
    CampaignStateError
        The campaign has not succeeded, or its result file is damaged.
    CampaignNotFoundError
        Its result has no spectra (a campaign of an earlier release, or its chunks were
        computed by one).
    """
    path, key = file_key(settings, campaign)
    file = sidecar_path(path, document(path, key), "spectra")
    if file is None or not file.is_file():
        raise CampaignNotFoundError(
            f"campaign {campaign.id}'s result has no range spectra (it was computed by an "
            "earlier release); run it again to have them"
        )
    return file


def result_document(settings: Settings, campaign: Campaign) -> dict[str, Any]:
    """Return the parsed result.json (shared: callers must not modify it).

    A `ResultDocument`: the summary is parsed once and cached; ``doc["customers"]`` and the
    other per-customer members are numpy arrays, memory-mapped from the sidecar or parsed
    once from an inline result.
    """
    return document(*file_key(settings, campaign))


def customer_arrays(settings: Settings, campaign: Campaign) -> PopulationArrays:
    """Return the campaign's per-customer arrays (shared and read-only)."""
    return _arrays_of(*file_key(settings, campaign))


def campaign_result(settings: Settings, campaign: Campaign) -> CampaignResult:
    """Return the campaign's `roadload.CampaignResult` (shared: treat it as read-only)."""
    path, key = file_key(settings, campaign)

    def make() -> CampaignResult:
        doc = document(path, key)
        if "customer_arrays" in doc:
            return _mapped_result(path, doc)
        # Inline: build it from the cached summary and arrays, without parsing again; the
        # directory is given for the spectra sidecar, mapped (not read) when there is one.
        return CampaignResult.from_dict(doc, base_dir=path.parent)

    try:
        return _RESULTS.get(key, make)
    except ResultError as exc:
        raise _damaged(path, str(exc)) from None


def check_criterion(doc: dict[str, Any], criterion: str | None) -> str:
    """Return ``criterion``, or the result's first one when None.

    Raises
    ------
    CampaignInputError
        The result has no such criterion.
    """
    criteria = list(doc["settings"]["criteria"])
    if criterion is None:
        return str(criteria[0])
    if criterion not in criteria:
        raise CampaignInputError(
            f"criterion must be one of {', '.join(criteria)} for this campaign, got {criterion!r}"
        )
    return criterion

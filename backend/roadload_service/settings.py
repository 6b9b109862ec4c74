"""The service's one typed configuration, read from ``ROADLOAD_*`` environment variables."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from urllib.parse import urlsplit

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Service configuration.

    Every field can be set with an environment variable ``ROADLOAD_<FIELD>`` (case-insensitive)
    or passed to the constructor (tests do).

    Attributes
    ----------
    data_dir : pathlib.Path
        Where files live: the embedded databases, uploads, survey arrays, campaign results.
    database_url : str
        SQLAlchemy URL of the application database. Default: the SQLite file ``roadload.db`` in
        `data_dir`. PostgreSQL: ``postgresql+psycopg://user:password@host:5432/db``.
    broker_url : str
        Celery broker URL. Default: kombu's SQLAlchemy transport on ``broker.sqlite`` in
        `data_dir`, a file of its own so queue traffic never contends with the app's locks.
    admin_password : pydantic.SecretStr or None
        Password of the bootstrap ``admin`` user; when unset the seed generates one.
    max_upload_bytes : int
        Largest accepted measurement upload, bytes.
    pagination_max_limit : int
        Largest page a list endpoint returns.
    max_virtual_customers, max_simulations_per_situation : int
        Upper bounds of a campaign's size, so one request cannot occupy the workers for days.
        Defaults: 1 000 000 virtual customers (results above 100 000 keep their per-customer
        arrays in a binary sidecar the API pages from) and 1 000 simulated customers.
    max_measurement_samples, max_measurement_channels : int
        Largest recording accepted at upload: time samples and channels (422 above them,
        nothing stored). Defaults: 20 million samples (11 h at 500 Hz), 256 channels.
    parse_timeout_s : float
        Wall-clock time an upload's parser process may take (also its CPU-time limit, whole
        seconds); past it the process is killed and the upload refused with 422.
    parse_memory_bytes : int
        Address space of an upload's parser process (``RLIMIT_AS``; its interpreter, numpy and
        asammdf take about 400 MB of it); a file needing more is refused with 413.
    parse_concurrency : int
        Uploads parsed at once by each API process; more wait for a free parser (503 after
        ``parse_timeout_s``).
    max_survey_rows : int
        Largest survey CSV imported into a dataset version, in respondent rows (422 above it,
        counted before the rows are parsed). Default: 100 000.
    max_campaign_samples : int
        Largest campaign accepted at submission, in simulated road samples: simulated
        customers × situations × profile length ÷ spatial step (422 above it). The default,
        10¹⁰, is about 30 times the paper's campaign (50 × 15 × 20 km ÷ 0.05 m).
    max_profile_samples : int
        Largest simulated road profile, in samples: profile length ÷ spatial step (422 at
        submission above it). One profile is generated whole, in a worker and again for a
        road download, so this bounds their memory (8 bytes a sample and a few copies). The
        default, 4·10⁶, is 200 km at 0.05 m, ten times the paper's profile.
    max_bootstrap_draws : int
        Largest bootstrap of a campaign, in customer evaluations (`roadload.bootstrap_work`:
        replicates × virtual customers when the customers are resampled one by one, up to
        10⁷; above, simulated customers × (virtual customers + replicates × histogram bins));
        422 at submission above it. Its memory is bounded whatever the size; this bounds its
        time, in the worker and in every comparison the API computes. The default, 3·10⁸, takes
        a million customers with up to about 250 simulated customers at 1000 replicates.
    max_study_variants : int
        Most variants of a sensitivity study, its baseline included (422 above it). Each
        variant meets every campaign limit on its own; a simulating variant costs a campaign's
        simulations, so this bounds a study's work to that many campaigns. Default: 40.
    max_active_jobs_per_user : int
        Queued or running jobs a user may have; one more is refused with 429. A comparison
        counts as one while the API computes it.
    login_rate_per_minute : int
        Sign-in attempts per client address and minute (bursts up to as many); 0: no limit.
    submit_rate_per_minute : int
        Job submissions per user and minute (bursts up to as many); 0: no limit.
    sqlite_busy_timeout_ms : int
        How long a SQLite connection waits for a lock before failing, ms.
    database_pool_size, database_max_overflow : int
        Connections each process keeps open, and how many more it may open under load.
    database_pool_timeout_s : float
        How long a request waits for a free connection before the API answers 503 with
        ``Retry-After``, s: a saturated server says so within seconds instead of holding the
        client for SQLAlchemy's default 30 s.
    api_threads : int
        Threads of each API process for the synchronous views (database work). Fewer than
        the pool's connections, so a request never waits for one it cannot get; and few,
        because Python threads share one interpreter lock: past a handful, more threads only
        interleave more requests more slowly, and under a burst every request gets late.
    cors_origins : list of str
        Origins (``https://host[:port]``) whose pages may call the API from a browser with a
        bearer token or API key. Empty (the default): no cross-origin access at all. Cookies
        are never honoured cross-origin, so the dashboard's session cannot be used from them.
    secret_key : pydantic.SecretStr or None
        Key signing session and bearer tokens (HS256), at least 32 bytes. When unset, one is
        generated on first start and kept in ``data_dir/secret_key`` (mode 0600), so restarts
        keep sessions valid.
    access_token_minutes : int
        Lifetime of a bearer or browser-session token, minutes.
    cookie_secure : bool
        Whether the session cookie carries the ``Secure`` attribute (set it behind HTTPS).
    max_event_streams_per_user : int
        Server-Sent Events streams (campaign progress) a user may have open at once, across
        all API processes; one more is refused with 429. Default 4.
    event_stream_recheck_s : float
        How often an open event stream checks its caller's credentials again (signed out,
        expired, revoked, user disabled, password or role changed) and ends if they no longer
        hold, s.
    max_anonymous_body_bytes : int
        Largest request body of a caller without credentials (sign-in forms are tiny): a
        larger one is refused with 413 before it is read, so no unauthenticated request makes
        the API buffer or parse more than this.
    large_body_bytes : int
        A request whose body is larger (or of unknown length) is a large request;
        credentials it carries are checked before its body is read (401 without reading it).
    max_concurrent_large_requests : int
        Large requests each API process reads at once; one more is answered 503 with
        ``Retry-After`` before its body is read.
    evidence_min_drives_for_std : int
        Accepted drives (one per upload) a road type needs before a dataset version built from
        estimations takes its standard deviations from them; with fewer, the road type keeps
        the previous version's stds (its means still come from the drives). Default 5.
    metrics_token : pydantic.SecretStr or None
        Bearer token a Prometheus server presents to read ``GET /metrics`` of the API
        (``Authorization: Bearer <token>``), at least 32 bytes. Admins may read it with their
        own credentials; anyone else gets 401/403, as queue sizes per kind are not public.
    metrics_dir : pathlib.Path or None
        Directory where a worker's pool processes keep their metric files (prometheus-client's
        multiprocess mode), emptied at the worker's start: one directory per worker. An API
        process on the same machine given the same directory serves those metrics on its
        ``/metrics`` too (``roadload serve`` sets ``<data dir>/metrics`` for both).
    worker_metrics_port : int or None
        Port on which each worker's main process serves its metrics (the sum over its pool
        processes) for Prometheus; None (the default): no listener.
    worker_metrics_host : str
        Address of that listener; the loopback by default, since it has no authentication.
    """

    model_config = SettingsConfigDict(env_prefix="ROADLOAD_", extra="ignore")

    data_dir: Path = Path("./roadload-data")
    database_url: str = ""
    broker_url: str = ""
    admin_password: SecretStr | None = None
    max_upload_bytes: int = Field(default=512 * 1024 * 1024, gt=0)
    pagination_max_limit: int = Field(default=500, gt=0)
    max_virtual_customers: int = Field(default=1_000_000, gt=0)
    max_simulations_per_situation: int = Field(default=1_000, gt=0)
    max_measurement_samples: int = Field(default=20_000_000, gt=0)
    max_measurement_channels: int = Field(default=256, gt=0)
    max_campaign_samples: int = Field(default=10_000_000_000, gt=0)
    parse_timeout_s: float = Field(default=60.0, gt=0)
    parse_memory_bytes: int = Field(default=4 * 1024**3, ge=256 * 1024**2)
    parse_concurrency: int = Field(default=2, gt=0)
    max_survey_rows: int = Field(default=100_000, gt=0)
    max_profile_samples: int = Field(default=4_000_000, gt=0)
    max_bootstrap_draws: int = Field(default=300_000_000, gt=0)
    max_study_variants: int = Field(default=40, gt=0)
    max_active_jobs_per_user: int = Field(default=25, gt=0)
    login_rate_per_minute: int = Field(default=100, ge=0)
    submit_rate_per_minute: int = Field(default=120, ge=0)
    sqlite_busy_timeout_ms: int = Field(default=30_000, ge=0)
    database_pool_size: int = Field(default=5, gt=0)
    database_max_overflow: int = Field(default=10, ge=0)
    database_pool_timeout_s: float = Field(default=5.0, gt=0)
    api_threads: int = Field(default=12, gt=0)
    cors_origins: list[str] = Field(default_factory=list)
    secret_key: SecretStr | None = None
    access_token_minutes: int = Field(default=12 * 60, gt=0)
    cookie_secure: bool = False
    max_event_streams_per_user: int = Field(default=4, gt=0)
    event_stream_recheck_s: float = Field(default=5.0, gt=0, le=60)
    max_anonymous_body_bytes: int = Field(default=64 * 1024, gt=0)
    large_body_bytes: int = Field(default=1024 * 1024, gt=0)
    max_concurrent_large_requests: int = Field(default=4, gt=0)
    evidence_min_drives_for_std: int = Field(default=5, ge=2)
    metrics_token: SecretStr | None = Field(default=None, min_length=32)
    metrics_dir: Path | None = None
    worker_metrics_port: int | None = Field(default=None, ge=1, le=65535)
    worker_metrics_host: str = "127.0.0.1"

    @field_validator("secret_key")
    @classmethod
    def _long_enough_key(cls, key: SecretStr | None) -> SecretStr | None:
        # HS256 with a key shorter than its 256-bit output can be brute-forced offline from
        # any one token (RFC 7518 §3.2 asks for at least 32 bytes).
        if key is not None and len(key.get_secret_value().encode()) < 32:
            raise ValueError("secret_key must be at least 32 bytes (RFC 7518 §3.2)")
        return key

    @field_validator("cors_origins")
    @classmethod
    def _exact_origins(cls, origins: list[str]) -> list[str]:
        # An origin is compared as a string: "*", a path or a trailing slash would either open
        # the API to every page or silently match none, so they are refused at start-up.
        for origin in origins:
            parts = urlsplit(origin)
            if (
                parts.scheme not in ("http", "https")
                or not parts.netloc
                or parts.path
                or parts.query
                or parts.fragment
            ):
                raise ValueError(
                    f"cors_origins: {origin!r} is not an origin like https://host[:port]"
                )
        return origins

    @model_validator(mode="after")
    def _fill_defaults(self) -> Settings:
        # The defaults depend on data_dir, so they are filled after it is known. An absolute path
        # keeps the URLs valid whatever the working directory of a worker subprocess is.
        root = self.data_dir.expanduser().resolve()
        self.data_dir = root
        if not self.database_url:
            self.database_url = f"sqlite:///{root / 'roadload.db'}"
        if not self.broker_url:
            self.broker_url = f"sqla+sqlite:///{root / 'broker.sqlite'}"
        return self


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Return the process's settings, read once from the environment.

    Returns
    -------
    Settings
        The same object on every call; ``get_settings.cache_clear()`` re-reads the environment.
    """
    return Settings()

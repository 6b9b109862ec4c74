# The roadload image: one image for the api, worker and migrate services of docker-compose.yml.
# Not built on the development machines (no Docker engine runs there); tests/deploy checks the
# compose file that uses it statically.
FROM python:3.11-slim-bookworm

# pg_dump/pg_restore for `roadload backup` / `roadload restore` against PostgreSQL (bookworm ships 15,
# the major version of the postgres service of docker-compose.yml).
RUN apt-get update \
    && apt-get install -y --no-install-recommends postgresql-client-15 \
    && rm -rf /var/lib/apt/lists/*

# NUMBA_CACHE_DIR in the data volume: compiled kernels survive container restarts.
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    ROADLOAD_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/data/numba-cache

WORKDIR /src
COPY pyproject.toml README.md ./
COPY backend ./backend
COPY worker ./worker
RUN pip install . && rm -rf /src

# An unprivileged user owning the data directory; a named volume mounted on /data copies this
# ownership on first use.
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin roadload \
    && mkdir -p /data && chown roadload:roadload /data
USER roadload
WORKDIR /data
VOLUME ["/data"]

EXPOSE 8000
CMD ["roadload", "api", "--host", "0.0.0.0", "--port", "8000"]

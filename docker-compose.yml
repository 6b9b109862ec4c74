# Production shape of roadload (ARCHITECTURE.md, "Embedded default and production"):
# PostgreSQL + Redis, a one-shot migration, the HTTP API and Celery workers.
#
#   # put the variables below in a .env file beside this one (never committed), then:
#   docker compose up -d --build
#   docker compose up -d --scale worker=4     # more workers; each runs a prefork pool
#
# Required variables (compose refuses to start without them):
#   POSTGRES_PASSWORD         password of the roadload database role
#   ROADLOAD_ADMIN_PASSWORD   password of the bootstrap `admin` user (set once, by the seed)
#   ROADLOAD_SECRET_KEY       key signing session and bearer tokens, the same for every API
#                             replica (e.g. `python3 -c "import secrets; print(secrets.token_urlsafe(32))"`)
#
# tests/deploy/test_compose.py validates this file against the Compose JSON schema and checks
# its shape; it is validated statically because no Docker engine runs on the build machines.

name: roadload

# The settings every roadload process reads (roadload_service.settings.Settings).
x-roadload-env: &roadload-env
  ROADLOAD_DATABASE_URL: postgresql+psycopg://roadload:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/roadload
  ROADLOAD_BROKER_URL: redis://redis:6379/0
  ROADLOAD_DATA_DIR: /data
  ROADLOAD_ADMIN_PASSWORD: ${ROADLOAD_ADMIN_PASSWORD:?set ROADLOAD_ADMIN_PASSWORD}
  ROADLOAD_SECRET_KEY: ${ROADLOAD_SECRET_KEY:?set ROADLOAD_SECRET_KEY}
  NUMBA_CACHE_DIR: /data/numba-cache

x-roadload-image: &roadload-image
  build: .
  image: roadload:latest
  # Uploads, survey arrays and results are files: every roadload service sees the same ones.
  volumes:
    - roadload-data:/data

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: roadload
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
      POSTGRES_DB: roadload
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U roadload -d roadload"]
      interval: 5s
      timeout: 5s
      retries: 20
      start_period: 10s
    restart: unless-stopped

  redis:
    image: redis:7
    # Append-only file: queued tasks survive a Redis restart (the reaper covers the rest).
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  # One shot: migrate the schema and create the first-start data, then exit 0. The API and the
  # workers start only after it succeeded, so several replicas never race to migrate.
  migrate:
    <<: *roadload-image
    command: ["roadload", "db", "upgrade", "--seed"]
    environment:
      <<: *roadload-env
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    <<: *roadload-image
    # One API process per core of the container's machine: Python runs one thread of a process
    # at a time. More containers (behind a proxy) scale further; all share the database.
    # No proxy stands in front of this API (port 8000 is published directly), so it trusts
    # no X-Forwarded-For: the sign-in limit counts each client by its own address. Behind a
    # reverse proxy, name it, e.g. `- --forwarded-allow-ips` `- "172.18.0.10"` (its address
    # or network on the compose network); never "*", which lets any client pick its address.
    command:
      - roadload
      - api
      - --host
      - 0.0.0.0
      - --port
      - "8000"
      - --processes
      - "${ROADLOAD_API_PROCESSES:-2}"
    environment:
      <<: *roadload-env
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      # python:3.11-slim has no curl; the interpreter is there anyway.
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s
    restart: unless-stopped

  # Scalable: no container_name and no host ports, so `--scale worker=N` can start N of them.
  worker:
    <<: *roadload-image
    command: ["roadload", "worker", "--loglevel", "info"]
    environment:
      <<: *roadload-env
    depends_on:
      migrate:
        condition: service_completed_successfully
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    # Celery's warm shutdown lets running chunks finish; unfinished ones are redelivered
    # (acks_late) or re-enqueued by the reaper.
    stop_grace_period: 60s
    restart: unless-stopped

volumes:
  roadload-data:
  postgres-data:
  redis-data:

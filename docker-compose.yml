# igbt deployment: PostgreSQL, the API, and re-identification workers.
#   docker compose up --build      (API on http://127.0.0.1:8000)
#   docker compose exec api igbt admin create-study --name lab1
#   docker compose --profile dask up --build   (+ a Dask scheduler and workers; the service's
#                                               screening is offloaded to them)
name: igbt

x-igbt-env: &igbt-env
  IGBT_DATABASE_URL: postgresql+psycopg://igbt:${POSTGRES_PASSWORD:-igbt}@postgres:5432/igbt
  IGBT_LOG_LEVEL: ${IGBT_LOG_LEVEL:-INFO}
  IGBT_INPROCESS_WORKER: "false"   # compute runs only in the worker service
  IGBT_JOB_STALE_SECONDS: "60"

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: igbt
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-igbt}
      POSTGRES_DB: igbt
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U igbt -d igbt"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  api:
    build:
      context: .
      dockerfile: service/Dockerfile
    image: igbt:latest
    command: ["python", "-m", "service"]
    environment:
      <<: *igbt-env
      IGBT_HOST: 0.0.0.0
      IGBT_PORT: "8000"
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 5
    restart: unless-stopped

  worker:
    build:
      context: .
      dockerfile: service/Dockerfile
    image: igbt:latest
    command: ["python", "-m", "service.worker"]
    environment:
      <<: *igbt-env
      IGBT_COMPUTE_ISOLATION: process
      # set to tcp://dask-scheduler:8786 with the dask profile (empty: compute locally)
      IGBT_DASK_SCHEDULER: ${IGBT_DASK_SCHEDULER:-}
    volumes:
      - numba-cache:/var/cache/igbt
    depends_on:
      postgres:
        condition: service_healthy
      api:
        condition: service_healthy   # the API has run the migrations
    deploy:
      replicas: 2
    healthcheck:
      disable: true
    restart: unless-stopped

  dask-scheduler:
    profiles: ["dask"]
    image: igbt:latest
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "127.0.0.1:8787:8787"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 2)"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  dask-worker:
    profiles: ["dask"]
    image: igbt:latest
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1", "--nworkers", "2"]
    volumes:
      - numba-cache:/var/cache/igbt
    depends_on:
      dask-scheduler:
        condition: service_healthy
    deploy:
      replicas: 2
    restart: unless-stopped

volumes:
  pgdata:
  numba-cache:

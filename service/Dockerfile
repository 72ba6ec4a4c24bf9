# igbt service image: API (`python -m service`) and workers (`python -m service.worker`).
# Build from the repository root:  docker build -f service/Dockerfile -t igbt .
FROM python:3.11-slim AS base

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/var/cache/igbt/numba \
    IGBT_CACHE_DIR=/var/cache/igbt/igbt \
    IGBT_HOST=0.0.0.0 \
    IGBT_PORT=8000

WORKDIR /app

# dependencies first (layer cache); service extras until pyproject lists them
COPY pyproject.toml README.md ./
RUN pip install --upgrade pip \
 && pip install "numpy>=1.26" "scipy>=1.11" "sympy>=1.12" "numba>=0.59" "fastapi>=0.110" "uvicorn>=0.29" \
        "pydantic>=2.6" "pydantic-settings>=2.2" "httpx>=0.27" "sqlalchemy>=2.0" "alembic>=1.13" \
        "psycopg[binary]>=3.1" "prometheus-client>=0.20" "rich>=13" "matplotlib>=3.8" "dask[distributed]>=2024.1" "plotly>=6"

COPY igbt_core ./igbt_core
COPY service ./service
COPY clients ./clients
RUN pip install --no-deps . \
 && useradd --system --uid 10001 --home /app igbt \
 && mkdir -p /var/cache/igbt /data \
 && chown -R igbt /var/cache/igbt /data

USER igbt
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
  CMD python -c "import os,urllib.request; urllib.request.urlopen(f'http://127.0.0.1:{os.environ.get(\"IGBT_PORT\",\"8000\")}/readyz', timeout=2)"

CMD ["python", "-m", "service"]

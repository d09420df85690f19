# Vantage image: build the locked environment with uv, run as a non-root user.
# Not exercised by the test suite (no Docker engine on the development machines).
FROM python:3.11-slim AS build
# a C compiler for the calibration's kernel (vantage.core.native), in the build stage only
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev && rm -rf /var/lib/apt/lists/*
RUN pip install --no-cache-dir uv==0.13.14
WORKDIR /app
ENV UV_LINK_MODE=copy UV_COMPILE_BYTECODE=1
COPY pyproject.toml uv.lock README.md ./
RUN uv sync --frozen --no-dev --no-install-project
COPY backend ./backend
COPY viewer ./viewer
COPY migrations ./migrations
COPY alembic.ini ./
RUN uv sync --frozen --no-dev && .venv/bin/python -m vantage.core.native.build

FROM python:3.11-slim AS runtime
RUN useradd --create-home --uid 10001 vantage
WORKDIR /app
COPY --from=build --chown=vantage:vantage /app /app
ENV PATH=/app/.venv/bin:$PATH \
    VANTAGE_DATA_DIR=/data \
    VANTAGE_HOST=0.0.0.0 \
    VANTAGE_PORT=8000
RUN mkdir -p /data && chown vantage:vantage /data
USER vantage
VOLUME ["/data"]
EXPOSE 8000
# `vantage serve` upgrades the database to the newest migration, then serves.
CMD ["vantage", "serve"]

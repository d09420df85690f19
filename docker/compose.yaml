# docker compose -f docker/compose.yaml up                      -> Vantage on SQLite in a volume
# docker compose -f docker/compose.yaml --profile postgres up   -> Vantage on PostgreSQL, jobs on `vantage worker`s
# docker compose -f docker/compose.yaml --profile postgres up --scale worker=3   -> three worker containers
# Bound to a non-loopback address in the container: set VANTAGE_TOKEN in your environment.
services:
  vantage:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      VANTAGE_DATA_DIR: /data
      # The container binds 0.0.0.0, so `vantage serve` refuses to start without a token (>= 16 characters).
      VANTAGE_TOKEN: ${VANTAGE_TOKEN:?set VANTAGE_TOKEN to a long random secret}
      VANTAGE_DATABASE_URL: ${VANTAGE_DATABASE_URL:-}
    volumes:
      - vantage-data:/data

  vantage-pg:
    profiles: ["postgres"]
    extends: vantage
    environment:
      VANTAGE_DATABASE_URL: postgresql+psycopg://vantage:vantage@postgres:5432/vantage
      # Imports and extensions go to the task queue in PostgreSQL; this container runs none of them.
      VANTAGE_QUEUE: procrastinate
    depends_on:
      postgres:
        condition: service_healthy
    ports: !override
      - "127.0.0.1:8001:8000"

  # Takes jobs from the queue; shares the database and the data volume with vantage-pg (which applies the
  # migrations, the queue's schema included, and names the data folder the workers check at start).
  worker:
    profiles: ["postgres"]
    extends: vantage-pg
    command: ["vantage", "worker", "--concurrency", "1"]
    ports: !reset []
    depends_on:
      vantage-pg:
        condition: service_started
    restart: unless-stopped

  postgres:
    profiles: ["postgres"]
    image: postgres:16
    environment:
      POSTGRES_USER: vantage
      POSTGRES_PASSWORD: vantage
      POSTGRES_DB: vantage
    volumes:
      - vantage-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U vantage"]
      interval: 2s
      retries: 30

volumes:
  vantage-data:
  vantage-pg:

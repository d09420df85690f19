# docker compose -f docker/compose.yaml up                      -> Vantage on SQLite in a volume
# docker compose -f docker/compose.yaml --profile postgres up   -> Vantage on PostgreSQL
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
    depends_on:
      postgres:
        condition: service_healthy
    ports: !override
      - "127.0.0.1:8001:8000"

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

"""Settings from environment variables with the ``VANTAGE_`` prefix (see ``.env.example``)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The checkout (or image) root: backend/vantage/settings.py -> parents[2].
PROJECT_ROOT = Path(__file__).resolve().parents[2]


class Settings(BaseSettings):
    """Runtime configuration. Every field reads ``VANTAGE_<NAME>`` from the environment."""

    model_config = SettingsConfigDict(env_prefix="VANTAGE_", extra="ignore")

    data_dir: Path = Field(
        default=PROJECT_ROOT / "var",
        description="Folder for the SQLite file, stored images and job scratch space; created on demand.",
    )
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL; default sqlite:///<data_dir>/vantage.sqlite3.",
    )
    host: str = Field(default="127.0.0.1", description="Address `vantage serve` binds to.")
    port: int = Field(default=8000, ge=1, le=65535, description="TCP port `vantage serve` listens on.")
    max_upload_mb: float = Field(default=2048, gt=0, description="Largest accepted upload (zip), MiB.")
    max_unzipped_mb: float = Field(default=4096, gt=0, description="Largest total size a zip may unpack to, MiB.")
    max_image_megapixels: float = Field(default=50, gt=0, description="Largest accepted image, megapixels.")
    workers: int = Field(default=2, ge=1, le=64, description="Processes for corner detection within a job.")
    resample: int = Field(default=20, ge=0, le=1000,
                          description="Jackknife groups per calibration for the resampled σ (0: no resampling).")
    token: SecretStr | None = Field(
        default=None,
        description="Shared secret for the API (Authorization: Bearer) and the login page; required to serve on "
                    "a non-loopback address. Unset or empty: no login.",
    )
    allowed_hosts: str = Field(
        default="",
        description="Comma-separated extra Host names (name or name:port) a server without a token answers to, "
                    "e.g. behind a reverse proxy; it always answers to 127.0.0.1, localhost and [::1] on its port.",
    )
    header_timeout_s: float = Field(default=10, gt=0, le=3600,
                                    description="A client must send a request's headers within this many seconds.")
    keep_alive_s: int = Field(default=5, ge=1, le=3600, description="Idle keep-alive connections close after this.")
    graceful_shutdown_s: int = Field(default=15, ge=1, le=3600,
                                     description="On SIGTERM, requests still running after this many seconds are cut.")
    max_connections: int = Field(default=500, ge=10, le=100_000,
                                 description="Connections at once; more are answered 503 at once.")
    plan_max_candidates: int = Field(default=2000, ge=1, le=100_000, description="Most candidates of one plan.")
    plan_max_work: float = Field(
        default=2e10, gt=0, description="Most estimated floating-point operations of one plan "
                                        "(candidates × stops³ and × stops × corners; README \"Plan\").")
    plan_max_memory_mb: float = Field(default=512, gt=0, description="Most array memory of one plan in flight, MiB.")
    plan_timeout_s: float = Field(default=120, gt=0, description="A plan over HTTP stops after this many seconds.")
    plan_concurrency: int = Field(default=2, ge=1, le=64,
                                  description="Plans computed at once over HTTP; the others wait for a turn.")
    rerun_url: str | None = Field(
        default=None, description="If set, imports stream poses live to this Rerun viewer (rerun+http://…/proxy).",
    )
    rerun_timeout_s: float = Field(
        default=2, gt=0, le=600,
        description="The live Rerun stream's connect and each send wait at most this long; an endpoint that does "
                    "not answer in time is dropped once, with a warning, and the import goes on without it.",
    )
    jobs: int = Field(default=1, ge=1, le=64,
                      description="Jobs the server runs at once in its own process (each detects on "
                                  "VANTAGE_WORKERS processes); the others wait their turn, queued.")
    job_max_work_s: float = Field(
        default=1800, gt=0,
        description="Most estimated work of one job (import, extension, re-solve), seconds on the reference "
                    "machine by the fixed cost model (docs/limits.md \"Jobs\"); a larger one is refused at once.")
    job_max_megapixels: float = Field(
        default=20_000, gt=0, description="Most megapixels one job decodes (images, intrinsics images and burst "
                                          "frames together); a larger one is refused at once.")
    job_stop_wait_s: float = Field(
        default=10, ge=0, le=3600,
        description="On SIGTERM, jobs running in the server get this many seconds to reach their next stage "
                    "boundary; one still running then is ended as interrupted (nothing of it is committed).")
    cancel_wait_s: float = Field(
        default=30, ge=0, le=3600,
        description="DELETE of a session whose job runs asks the job to stop and waits this long for it to "
                    "reach its next stage boundary; still running then, the answer is 202 (DELETE again).",
    )

    queue: Literal["inline", "procrastinate"] = Field(
        default="inline",
        description="Where jobs run: `inline` in the server's process, or `procrastinate`: a task queue in "
                    "PostgreSQL that `vantage worker` processes on any machine take jobs from.",
    )
    worker_stall_s: float = Field(
        default=30, ge=2, le=3600,
        description="A worker whose heartbeat (sent every fifth of this) is older than this many seconds is "
                    "taken for dead and its job is run again from the start by another worker.",
    )
    job_attempts: int = Field(
        default=3, ge=1, le=20, description="Runs of a queued job before it is failed (lost workers, database errors).",
    )

    @field_validator("token", mode="before")
    @classmethod
    def _empty_token_is_none(cls, value: object) -> object:
        return None if value is None or (isinstance(value, str) and not value.strip()) else value

    @property
    def resolved_database_url(self) -> str:
        """The database URL in force: the configured one, or the SQLite file in the data dir."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'vantage.sqlite3').as_posix()}"

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 2**20)

    @property
    def max_unzipped_bytes(self) -> int:
        return int(self.max_unzipped_mb * 2**20)

    def ensure_data_dir(self) -> Path:
        """Create the data dir (and parents) if missing; return it."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        return self.data_dir


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment."""
    return Settings()

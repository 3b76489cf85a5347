"""Service settings, read from ``GAITLAB_*`` environment variables (pydantic-settings)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the service can be told; every field maps to ``GAITLAB_<FIELD>``.

    ``api_keys`` is a comma-separated list of keys; ``api_keys_file`` names a file with one key per line,
    either the key itself or ``sha256:<hex digest>`` so the server never needs the key in plain text.
    """

    model_config = SettingsConfigDict(env_prefix="GAITLAB_", extra="ignore")

    data_dir: Path = Field(default=Path("gaitlab-data"), description="SQLite database and files")
    api_keys: SecretStr | None = Field(default=None, description="comma-separated API keys")
    api_keys_file: Path | None = Field(default=None, description="file with one key or sha256:<hex> per line")
    dask_scheduler: str | None = Field(default=None, description="dask.distributed scheduler address")
    workers: int = Field(default=2, ge=1, le=64, description="job worker processes (analyses, simulated runs)")
    interactive_workers: int = Field(
        default=1,
        ge=1,
        le=64,
        description="worker processes for interactive "
        "requests (uploads, simulations, ask/tell, recordings), apart from the jobs",
    )
    worker_max_tasks: int = Field(
        default=50,
        ge=1,
        description="calls a worker process serves before it is replaced by a fresh one (keeps its memory flat)",
    )
    worker_memory_bytes: int | None = Field(
        default=3 * 2**30,
        gt=0,
        description="resident memory one worker "
        "process may use: a worker over it is stopped and its call fails "
        "413 (checked every 0.2 s)",
    )
    worker_address_space_bytes: int | None = Field(
        default=16 * 2**30,
        gt=0,
        description="address-space cap of "
        "each worker (RLIMIT_AS; reservations count, so set it well "
        "above worker_memory_bytes): a larger allocation fails at once",
    )

    max_upload_bytes: int = Field(default=512 * 2**20, gt=0, description="largest accepted request body")
    max_rows: int = Field(default=5_000_000, gt=0, description="most rows a table may declare")
    max_columns: int = Field(default=512, gt=0, description="most columns a table may declare")
    max_uncompressed_bytes: int = Field(default=2 * 2**30, gt=0, description="largest declared encoded size")
    max_decoded_bytes: int = Field(
        default=512 * 2**20,
        gt=0,
        description="largest decoded size of a table's columns (rows x 8 bytes per column), checked before decoding",
    )
    max_refits: int = Field(default=200, ge=10, description="most model refits one analysis may ask for")
    max_bootstrap: int = Field(default=2000, ge=10, description="most bootstrap resamples one analysis may ask for")
    max_optimization_cycles: int = Field(default=3000, gt=0, description="simulated run: iterations x cycles cap")
    min_free_bytes: int = Field(
        default=16 * 2**20,
        ge=0,
        description="free space kept on the data directory's disk: writes that would leave less are refused with 507",
    )
    max_json_bytes: int = Field(default=2**20, gt=0, description="largest JSON request body")
    max_simulated_samples: int = Field(default=600_000, gt=0, description="cycles x trials x samples cap")

    request_timeout_s: float = Field(default=120.0, gt=0, description="wall time for one request")
    job_timeout_s: float = Field(default=1800.0, gt=0, description="wall time for one job")
    job_max_attempts: int = Field(default=2, ge=1, description="runs of a job interrupted by restarts")
    max_wait_s: float = Field(default=60.0, ge=0, description="longest 'Prefer: wait=N' honoured")
    page_size: int = Field(default=50, ge=1, le=1000, description="default page size of listings")

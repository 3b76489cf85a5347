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
    workers: int = Field(default=2, ge=1, le=64, description="job worker processes")

    max_upload_bytes: int = Field(default=512 * 2**20, gt=0, description="largest accepted request body")
    max_rows: int = Field(default=5_000_000, gt=0, description="most rows a table may declare")
    max_columns: int = Field(default=512, gt=0, description="most columns a table may declare")
    max_uncompressed_bytes: int = Field(default=2 * 2**30, gt=0, description="largest declared decoded size")
    max_json_bytes: int = Field(default=2**20, gt=0, description="largest JSON request body")
    max_simulated_samples: int = Field(default=600_000, gt=0, description="cycles x trials x samples cap")

    request_timeout_s: float = Field(default=120.0, gt=0, description="wall time for one request")
    job_timeout_s: float = Field(default=1800.0, gt=0, description="wall time for one job")
    job_max_attempts: int = Field(default=2, ge=1, description="runs of a job interrupted by restarts")
    max_wait_s: float = Field(default=60.0, ge=0, description="longest 'Prefer: wait=N' honoured")
    page_size: int = Field(default=50, ge=1, le=1000, description="default page size of listings")

"""Metadata and jobs in SQLite (WAL); tables and recordings as files under the data directory.

Files are written to ``tmp/`` then fsynced and renamed into place; a dataset row is inserted only after its
file is whole (row last), and the file is removed again when the row cannot be written (a full disk), so a
dataset is its file and its row or nothing. The sweep at start reconciles what a crash between the two left:
files without a row and rows without a file are removed. Writes that would leave less than
``min_free_bytes`` free on the data directory's disk are refused (`DiskFull`), so SQLite keeps room for
its journal.

Listings are keyset-paged on (created, id) within one tenant: a cursor names a position among the tenant's
own items and reveals nothing about other tenants.
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import shutil
import sqlite3
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from gaitlab.io import fsync_directory

SCHEMA = """
CREATE TABLE IF NOT EXISTS tenants (digest TEXT PRIMARY KEY, tenant TEXT NOT NULL, first_seen REAL NOT NULL);
CREATE TABLE IF NOT EXISTS datasets (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT UNIQUE NOT NULL, tenant TEXT NOT NULL, name TEXT NOT NULL,
    created REAL NOT NULL, size INTEGER NOT NULL, sha256 TEXT NOT NULL, summary TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT UNIQUE NOT NULL, tenant TEXT NOT NULL, kind TEXT NOT NULL,
    status TEXT NOT NULL, params TEXT NOT NULL, result TEXT, error TEXT, attempts INTEGER NOT NULL DEFAULT 0,
    created REAL NOT NULL, started REAL, finished REAL, notes TEXT NOT NULL DEFAULT '[]');
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status, seq);
CREATE TABLE IF NOT EXISTS sessions (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT UNIQUE NOT NULL, tenant TEXT NOT NULL, created REAL NOT NULL,
    updated REAL NOT NULL, version INTEGER NOT NULL, config TEXT NOT NULL, state TEXT, history TEXT NOT NULL,
    job_id TEXT);
CREATE INDEX IF NOT EXISTS datasets_page ON datasets (tenant, created, id);
CREATE INDEX IF NOT EXISTS jobs_page ON jobs (tenant, kind, created, id);
CREATE INDEX IF NOT EXISTS sessions_page ON sessions (tenant, created, id);
"""

ACTIVE = ("queued", "running")
Position = tuple[float, str]  # (created, id) of the last item of a page
Page = tuple[list[dict[str, Any]], Position | None]


def new_id(prefix: str) -> str:
    return f"{prefix}_{secrets.token_hex(8)}"


class DiskFull(OSError):
    """A write refused because it would leave less than the reserved free space (errno ENOSPC)."""

    def __init__(self, needed: int, free: int, reserve: int) -> None:
        super().__init__(
            errno.ENOSPC, f"writing {needed} bytes would leave less than {reserve} bytes free ({free} free)"
        )


class Storage:
    """Thread-safe access to ``<data_dir>/gaitlab.sqlite3`` and the file tree beside it."""

    def __init__(self, data_dir: Path, min_free_bytes: int = 0) -> None:
        self.root = Path(data_dir).resolve()
        self.min_free_bytes = int(min_free_bytes)
        for sub in ("datasets", "recordings", "tmp"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.db_path = self.root / "gaitlab.sqlite3"
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.db_path, check_same_thread=False, isolation_level=None, timeout=30)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # -- low level -------------------------------------------------------------------------------------
    def _run(self, sql: str, args: Iterable[Any] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, tuple(args)).fetchall()

    def _change(self, sql: str, args: Iterable[Any] = ()) -> int:
        with self._lock:
            return self._db.execute(sql, tuple(args)).rowcount

    def _page(
        self,
        table: str,
        where: str,
        args: tuple[Any, ...],
        after: Position | None,
        limit: int,
    ) -> tuple[list[sqlite3.Row], Position | None]:
        """One page of ``table`` rows matching ``where`` in (created, id) order, after ``after``."""
        sql, args = f"SELECT * FROM {table} WHERE {where}", tuple(args)
        if after is not None:
            sql += " AND (created > ? OR (created = ? AND id > ?))"
            args += (after[0], after[0], after[1])
        rows = self._run(sql + " ORDER BY created, id LIMIT ?", (*args, limit + 1))
        more = len(rows) > limit
        rows = rows[:limit]
        return rows, ((rows[-1]["created"], rows[-1]["id"]) if more else None)

    # -- space -----------------------------------------------------------------------------------------
    def free_bytes(self) -> int:
        stat = os.statvfs(self.root)
        return stat.f_bavail * stat.f_frsize

    def reserve(self, nbytes: int) -> None:
        """Raise `DiskFull` unless ``nbytes`` more still leave ``min_free_bytes`` free."""
        free = self.free_bytes()
        if free - nbytes < self.min_free_bytes:
            raise DiskFull(nbytes, free, self.min_free_bytes)

    # -- paths -----------------------------------------------------------------------------------------
    def dataset_path(self, dataset_id: str) -> Path:
        return self.root / "datasets" / f"{dataset_id}.parquet"

    def recording_path(self, owner_id: str) -> Path:
        """The .rrd of a job or a dataset."""
        return self.root / "recordings" / f"{owner_id}.rrd"

    def temp_path(self, suffix: str) -> Path:
        return self.root / "tmp" / f"{secrets.token_hex(12)}{suffix}"

    def sweep(self) -> dict[str, int]:
        """At start: drop half-written temporaries, files no row points to and dataset rows without a file."""
        removed = {"temporary": 0, "orphan": 0}
        for item in (self.root / "tmp").iterdir():
            shutil.rmtree(item) if item.is_dir() else item.unlink(missing_ok=True)
            removed["temporary"] += 1
        removed["row without file"] = 0
        for row in self._run("SELECT id FROM datasets"):
            if not self.dataset_path(row["id"]).is_file():
                self._change("DELETE FROM datasets WHERE id = ?", (row["id"],))
                removed["row without file"] += 1
        known = {r["id"] for r in self._run("SELECT id FROM datasets")}
        for item in (self.root / "datasets").iterdir():
            if item.name.startswith(".") or item.stem not in known:
                item.unlink(missing_ok=True)
                removed["orphan"] += 1
        owners = known | {r["id"] for r in self._run("SELECT id FROM jobs")}
        for item in (self.root / "recordings").iterdir():
            if item.name.startswith(".") or item.stem not in owners:
                item.unlink(missing_ok=True)
                removed["orphan"] += 1
        return removed

    # -- tenants ---------------------------------------------------------------------------------------
    def register_tenants(self, digests: Iterable[str], tenant_of) -> None:
        now = time.time()
        for d in digests:
            self._change(
                "INSERT OR IGNORE INTO tenants (digest, tenant, first_seen) VALUES (?, ?, ?)", (d, tenant_of(d), now)
            )

    # -- datasets --------------------------------------------------------------------------------------
    def add_dataset(
        self, tenant: str, temp_file: Path, name: str, sha256: str, summary: dict[str, Any]
    ) -> dict[str, Any]:
        """Move a complete, validated temp file into place, then make it visible (row last); when the row
        cannot be written (a full disk) the file is removed again and the error raised."""
        dataset_id = new_id("ds")
        target = self.dataset_path(dataset_id)
        with open(temp_file, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(temp_file, target)
        try:
            fsync_directory(target.parent)
            size = target.stat().st_size
            self._change(
                "INSERT INTO datasets (id, tenant, name, created, size, sha256, summary) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (dataset_id, tenant, name, time.time(), size, sha256, json.dumps(summary)),
            )
        except BaseException:
            target.unlink(missing_ok=True)
            raise
        return self.get_dataset(tenant, dataset_id)  # type: ignore[return-value]

    @staticmethod
    def _dataset_row(row: sqlite3.Row) -> dict[str, Any]:
        return {
            "id": row["id"],
            "name": row["name"],
            "created": row["created"],
            "size": row["size"],
            "sha256": row["sha256"],
            **json.loads(row["summary"]),
        }

    def get_dataset(self, tenant: str, dataset_id: str) -> dict[str, Any] | None:
        rows = self._run("SELECT * FROM datasets WHERE id = ? AND tenant = ?", (dataset_id, tenant))
        return self._dataset_row(rows[0]) if rows else None

    def list_datasets(self, tenant: str, after: Position | None, limit: int) -> Page:
        rows, nxt = self._page("datasets", "tenant = ?", (tenant,), after, limit)
        return [self._dataset_row(r) for r in rows], nxt

    def open_dataset_file(self, tenant: str, dataset_id: str) -> tuple[dict[str, Any], Any] | None:
        """The dataset and its file opened for reading, or None. The file is opened before the row is read:
        a delete racing this call either comes first (None) or leaves the open file whole to the reader."""
        try:
            handle = open(self.dataset_path(dataset_id), "rb")
        except FileNotFoundError:
            return None
        dataset = self.get_dataset(tenant, dataset_id)
        if dataset is None:
            handle.close()
            return None
        return dataset, handle

    def delete_dataset(self, tenant: str, dataset_id: str) -> bool:
        """Remove the row, then the files (a reader holding the file open still reads it whole)."""
        if not self._change("DELETE FROM datasets WHERE id = ? AND tenant = ?", (dataset_id, tenant)):
            return False
        self.dataset_path(dataset_id).unlink(missing_ok=True)
        self.recording_path(dataset_id).unlink(missing_ok=True)
        return True

    # -- jobs ------------------------------------------------------------------------------------------
    def add_job(self, tenant: str, kind: str, params: dict[str, Any], prefix: str) -> str:
        job_id = new_id(prefix)
        self._change(
            "INSERT INTO jobs (id, tenant, kind, status, params, created) VALUES (?, ?, ?, 'queued', ?, ?)",
            (job_id, tenant, kind, json.dumps(params), time.time()),
        )
        return job_id

    @staticmethod
    def _job_row(row: sqlite3.Row) -> dict[str, Any]:
        return {
            "id": row["id"],
            "tenant": row["tenant"],
            "kind": row["kind"],
            "status": row["status"],
            "params": json.loads(row["params"]),
            "result": json.loads(row["result"]) if row["result"] else None,
            "error": json.loads(row["error"]) if row["error"] else None,
            "attempts": row["attempts"],
            "created": row["created"],
            "started": row["started"],
            "finished": row["finished"],
            "notes": json.loads(row["notes"]),
        }

    def get_job(self, job_id: str, tenant: str | None = None, kind: str | None = None) -> dict[str, Any] | None:
        rows = self._run("SELECT * FROM jobs WHERE id = ?", (job_id,))
        if not rows or (tenant is not None and rows[0]["tenant"] != tenant) or (kind and rows[0]["kind"] != kind):
            return None
        return self._job_row(rows[0])

    def list_jobs(self, tenant: str, kind: str, after: Position | None, limit: int) -> Page:
        rows, nxt = self._page("jobs", "tenant = ? AND kind = ?", (tenant, kind), after, limit)
        return [self._job_row(r) for r in rows], nxt

    def remove_job_files(self, job_id: str) -> None:
        """Remove what a failed or stopped job may have left: its recording."""
        self.recording_path(job_id).unlink(missing_ok=True)

    def active_jobs(self) -> list[dict[str, Any]]:
        return [
            self._job_row(r) for r in self._run("SELECT * FROM jobs WHERE status IN ('queued', 'running') ORDER BY seq")
        ]

    def mark_running(self, job_id: str) -> None:
        self._change(
            "UPDATE jobs SET status = 'running', started = ?, attempts = attempts + 1 WHERE id = ?",
            (time.time(), job_id),
        )

    def requeue(self, job_id: str, note: str) -> None:
        with self._lock:
            row = self._db.execute("SELECT notes FROM jobs WHERE id = ?", (job_id,)).fetchone()
            notes = json.loads(row["notes"]) + [note]
            self._db.execute(
                "UPDATE jobs SET status = 'queued', started = NULL, notes = ? WHERE id = ?", (json.dumps(notes), job_id)
            )

    def finish_job(self, job_id: str, result: dict[str, Any] | None, error: dict[str, Any] | None) -> None:
        self._change(
            "UPDATE jobs SET status = ?, result = ?, error = ?, finished = ? WHERE id = ?",
            (
                "failed" if error else "done",
                json.dumps(result) if result is not None else None,
                json.dumps(error) if error else None,
                time.time(),
                job_id,
            ),
        )

    # -- optimization sessions -------------------------------------------------------------------------
    def add_session(
        self,
        tenant: str,
        config: dict[str, Any],
        state: str | None,
        job_id: str | None = None,
        session_id: str | None = None,
    ) -> str:
        session_id = session_id or new_id("op")
        now = time.time()
        self._change(
            "INSERT INTO sessions (id, tenant, created, updated, version, config, state, history, job_id) "
            "VALUES (?, ?, ?, ?, 0, ?, ?, '[]', ?)",
            (session_id, tenant, now, now, json.dumps(config), state, job_id),
        )
        return session_id

    @staticmethod
    def _session_row(row: sqlite3.Row) -> dict[str, Any]:
        return {
            "id": row["id"],
            "created": row["created"],
            "updated": row["updated"],
            "version": row["version"],
            "config": json.loads(row["config"]),
            "state": row["state"],
            "history": json.loads(row["history"]),
            "job_id": row["job_id"],
        }

    def get_session(self, tenant: str, session_id: str) -> dict[str, Any] | None:
        rows = self._run("SELECT * FROM sessions WHERE id = ? AND tenant = ?", (session_id, tenant))
        return self._session_row(rows[0]) if rows else None

    def list_sessions(self, tenant: str, after: Position | None, limit: int) -> Page:
        rows, nxt = self._page("sessions", "tenant = ?", (tenant,), after, limit)
        return [self._session_row(r) for r in rows], nxt

    def update_session(self, session_id: str, version: int, state: str, entry: dict[str, Any]) -> bool:
        """Append one history entry and the new optimizer state if nobody else did first (optimistic lock)."""
        with self._lock:
            row = self._db.execute("SELECT history, version FROM sessions WHERE id = ?", (session_id,)).fetchone()
            if row is None or row["version"] != version:
                return False
            history = json.loads(row["history"]) + [entry]
            self._db.execute(
                "UPDATE sessions SET state = ?, history = ?, version = ?, updated = ? WHERE id = ?",
                (state, json.dumps(history), version + 1, time.time(), session_id),
            )
            return True

"""API keys: ``Authorization: Bearer <key>``; only SHA-256 digests are kept; each key is one tenant."""

from __future__ import annotations

import hashlib
import hmac
import re
from dataclasses import dataclass
from pathlib import Path

from fastapi import Request

from .problems import Problem
from .settings import Settings

LOCAL_TENANT = "local"
MIN_KEY_LENGTH = 16
_DIGEST = re.compile(r"^sha256:([0-9a-fA-F]{64})$")


def hash_key(key: str) -> str:
    """Hex SHA-256 of a key (keys are long random tokens, so an unsalted fast hash is the usual choice)."""
    return hashlib.sha256(key.encode()).hexdigest()


def tenant_of(digest: str) -> str:
    """A tenant id derived from the key digest (not reversible to the key)."""
    return "t_" + hashlib.sha256(("tenant:" + digest).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class KeyRing:
    """The configured key digests; empty means an open, loopback-only server."""

    digests: tuple[str, ...]

    @property
    def open(self) -> bool:
        return not self.digests

    def tenant(self, key: str) -> str | None:
        digest = hash_key(key)
        match = None
        for known in self.digests:  # compare every digest in constant time
            if hmac.compare_digest(known, digest):
                match = known
        return tenant_of(match) if match else None


def _parse_entry(entry: str, origin: str) -> str:
    found = _DIGEST.match(entry)
    if found:
        return found.group(1).lower()
    if len(entry) < MIN_KEY_LENGTH:
        raise ValueError(f"{origin}: API keys must be at least {MIN_KEY_LENGTH} characters")
    return hash_key(entry)


def load_keys(settings: Settings) -> KeyRing:
    """Hash the keys from ``GAITLAB_API_KEYS`` and ``GAITLAB_API_KEYS_FILE`` (comments with #)."""
    digests: list[str] = []
    if settings.api_keys is not None:
        digests += [
            _parse_entry(k.strip(), "GAITLAB_API_KEYS")
            for k in settings.api_keys.get_secret_value().split(",")
            if k.strip()
        ]
    if settings.api_keys_file is not None:
        path = Path(settings.api_keys_file)
        for n, line in enumerate(path.read_text().splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if line:
                digests.append(_parse_entry(line, f"{path}:{n}"))
    return KeyRing(tuple(dict.fromkeys(digests)))


def require_tenant(request: Request) -> str:
    """FastAPI dependency: the caller's tenant, or 401 problem+json."""
    ring: KeyRing = request.app.state.keys
    if ring.open:
        return LOCAL_TENANT
    challenge = {"WWW-Authenticate": 'Bearer realm="gaitlab"'}
    header = request.headers.get("authorization", "")
    scheme, _, key = header.partition(" ")
    if scheme.lower() != "bearer" or not key.strip():
        raise Problem(401, "missing API key: send 'Authorization: Bearer <key>'", headers=challenge)
    tenant = ring.tenant(key.strip())
    if tenant is None:
        raise Problem(401, "unknown API key", headers=challenge)
    return tenant

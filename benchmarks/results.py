"""benchmarks/RESULTS.md: each benchmark owns one ``## Heading`` section and replaces only that."""

from __future__ import annotations

import re
from pathlib import Path

from gaitlab.io import atomic_write_text

RESULTS = Path(__file__).with_name("RESULTS.md")


def write_section(heading: str, section: str, path: Path = RESULTS) -> None:
    """Replace the section that starts with ``## heading`` (up to the next ``## ``) by ``section``, or append
    it; the file is re-read just before writing and replaced atomically."""
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    pattern = re.compile(rf"^## {re.escape(heading)}\n.*?(?=^## |\Z)", re.S | re.M)
    body = section.strip() + "\n\n"
    text = pattern.sub(lambda _: body, text) if pattern.search(text) else text.rstrip() + "\n\n" + body
    atomic_write_text(path, text.rstrip() + "\n")


def publish(heading: str, lines: list[str], write: bool) -> str:
    """Print a benchmark's section (``lines`` joined) and, with ``write``, put it in RESULTS.md."""
    section = "\n".join(lines)
    print(section)
    if write:
        write_section(heading, section)
    return section

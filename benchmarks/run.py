"""Run every benchmark in this folder and update benchmarks/RESULTS.md (``make bench``).

Each ``bench_*.py`` runs in its own process with ``--write``, one after another (they time themselves, so
they must not share the 2 cores); ``python -m benchmarks.run phase model`` runs only those.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    names = argv if argv is not None else sys.argv[1:]
    found = sorted(p.stem.removeprefix("bench_") for p in Path(__file__).parent.glob("bench_*.py"))
    unknown = sorted(set(names) - set(found))
    if unknown:
        print(f"unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(found)}", file=sys.stderr)
        return 2
    failed = []
    for name in names or found:
        print(f"== bench_{name}", flush=True)
        if subprocess.run([sys.executable, "-m", f"benchmarks.bench_{name}", "--write"]).returncode != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

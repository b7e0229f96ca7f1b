"""Run every ``benchmarks/bench_*.py`` and print one JSON document with all their results.

Usage::

    python benchmarks/run_all.py [--out results.json] [NAME ...]

Each benchmark is a standalone script printing one JSON document on stdout; this runner
starts each in its own process (so timings are not disturbed by the others), collects the
documents under their names, and exits non-zero when a benchmark fails to run or reports a
target figure it did not reach (any ``"pass": false`` in its output).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def _failed_targets(doc: Any, path: str = "") -> list[str]:
    """Paths of every ``"pass": false`` inside ``doc``."""
    found: list[str] = []
    if isinstance(doc, dict):
        for key, value in doc.items():
            where = f"{path}.{key}" if path else str(key)
            if key == "pass" and value is False:
                found.append(path or "<root>")
            else:
                found.extend(_failed_targets(value, where))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            found.extend(_failed_targets(value, f"{path}[{i}]"))
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="benchmark names (e.g. shapes); default: all")
    parser.add_argument("--out", type=Path, help="also write the combined JSON here")
    args = parser.parse_args()
    scripts = sorted(HERE.glob("bench_*.py"))
    if args.names:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in args.names]
    results: dict[str, Any] = {}
    status = 0
    for script in scripts:
        name = script.stem.removeprefix("bench_")
        print(f"running {name} ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, str(script)], capture_output=True, text=True, check=False
        )
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            results[name] = {"error": proc.stderr.strip().splitlines()[-1:], "wall_s": wall}
            status = 1
            continue
        doc = json.loads(proc.stdout)
        failed = _failed_targets(doc)
        results[name] = {"wall_s": round(wall, 2), "failed_targets": failed, "result": doc}
        if failed:
            status = 1
    text = json.dumps(results, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n", encoding="utf-8")
    return status


if __name__ == "__main__":
    sys.exit(main())

"""The test suite's CPU seconds per module, from ``pytest --cpu-report=PATH`` (tests/conftest.py).

    python -m pytest -p no:cacheprovider --cpu-report=/tmp/cpu.jsonl tests
    python -m bench.suite_cpu /tmp/cpu.jsonl [/tmp/cpu-before.jsonl]

CPU seconds (the pytest process and every child it reaped) do not depend on the machine's load
the way wall seconds do, so two runs on a shared machine compare. With a second file, each
module's figure before and after."""

from __future__ import annotations

import json
import sys


def load(path: str) -> dict[str, dict]:
    """The last line of each module in ``path`` (a rerun replaces an earlier one)."""
    with open(path) as lines:
        return {row["module"]: row for row in map(json.loads, filter(str.strip, lines))}


def main(argv: list[str]) -> int:
    if not argv or len(argv) > 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    after = load(argv[0])
    before = load(argv[1]) if len(argv) == 2 else {}
    rows = sorted(after.values(), key=lambda row: -row["cpu_s"])
    if before:
        print(f"{'module':56} {'before':>8} {'CPU s':>8} {'wall s':>8} {'procs':>6}")
    else:
        print(f"{'module':56} {'CPU s':>8} {'wall s':>8} {'procs':>6}")
    for row in rows:
        old = before.get(row["module"], {}).get("cpu_s")
        then = "" if not before else f" {old if old is not None else '-':>8}"
        procs = row.get("processes", "-")
        print(f"{row['module']:56}{then} {row['cpu_s']:8.1f} {row['wall_s']:8.1f} {procs:>6}")
    total = sum(row["cpu_s"] for row in rows)
    then_total = sum(before.get(row["module"], {}).get("cpu_s", 0) for row in rows)
    then = "" if not before else f" {then_total:8.1f}"
    wall = sum(row["wall_s"] for row in rows)
    procs = sum(row.get("processes", 0) for row in rows)
    print(f"{'total':56}{then} {total:8.1f} {wall:8.1f} {procs:>6}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

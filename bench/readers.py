"""Reading a text log: odos's row-checked reader against the reader it replaced (the whole file
flattened by np.fromstring and reshaped, which shifted a ragged row's columns silently), on the
same files in the same run; and the row-by-row fallback on a file with one bad line at its end.

    python -m bench.readers [--lines 1000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from odos.trajectory import LogFormatError, read_wheel_log

from .common import save, table


def baseline_read(path: Path) -> np.ndarray:
    """The old reader (issue 19 point 7's "before"): no line boundaries."""
    header, _, body = path.read_text().partition("\n")
    flat = np.fromstring(body.replace(",", " "), sep=" ")  # noqa: NPY201
    return flat.reshape(-1, 3)


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(3)
    n = args.lines
    t = 1000.0 + np.cumsum(rng.uniform(0.008, 0.012, n))
    rows = []
    with tempfile.TemporaryDirectory() as d:
        clean = Path(d) / "wheels.csv"
        np.savetxt(
            clean,
            np.column_stack([t, rng.normal(5, 1, n), rng.normal(5, 1, n)]),
            fmt="%.6f",
            delimiter=",",
            header="t,wr,wl",
            comments="",
        )
        bad = Path(d) / "bad.csv"
        bad.write_text(clean.read_text() + "1e9,abc,1\n")

        def refuse():
            try:
                read_wheel_log(bad)
            except LogFormatError:
                return
            raise AssertionError("the bad line was not found")

        old = best(lambda: baseline_read(clean), args.repeat)
        new = best(lambda: read_wheel_log(clean), args.repeat)
        fallback = best(refuse, args.repeat)
        for name, s in (
            ("before: np.fromstring + reshape", old),
            ("row-checked (np.loadtxt)", new),
            ("bad last line found (row-by-row fallback)", fallback),
        ):
            rows.append({"reader": name, "lines/s": n / s, "time vs before": s / old})
    print(table(rows, ["reader", "lines/s", "time vs before"]))
    print(f"written to {save('readers', {'lines': n, 'rows': rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

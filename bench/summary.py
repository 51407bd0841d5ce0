"""The targets of the performance work, met or missed, from the JSON the benchmarks of this run
wrote to bench/results/ (each figure a ratio against a baseline measured in the same run).

    python -m bench.summary
"""

from __future__ import annotations

import json

from .common import RESULTS, table


def _load(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def targets() -> list[dict]:
    out = []

    def add(target: str, figure: str, met: bool | None, baseline: str) -> None:
        state = "not run" if met is None else ("met" if met else "missed")
        out.append({"target": target, "figure": figure, "baseline": baseline, "": state})

    cost = _load("cost")
    for n in (1, 25, 100):
        rows = {r["layout"]: r for r in (cost or {}).get("rows", []) if r["robots"] == n}
        new, old = rows.get("compose"), rows.get("baseline")
        if new and old:
            ratio = new["total_us"] / old["total_us"]
            # CPU per sample of a process that could not keep up is no figure: it is starved
            lost = [r for r in (new, old) if r["outputs"] < 0.99 * r["samples"]]
            add(
                f"CPU per wheel sample, {n} robot(s): at most half of main's",
                f"{new['total_us']:.0f} / {old['total_us']:.0f} us = {ratio:.2f}"
                + (
                    "; outputs lost: " + ", ".join(f"{r['outputs']}/{r['samples']}" for r in lost)
                    if lost
                    else ""
                ),
                ratio <= 0.5 and not lost,
                "main before the work, same run",
            )
        else:
            add(f"CPU per wheel sample, {n} robot(s): at most half of main's", "", None, "")
    if cost:
        raw = {r["robots"]: r for r in cost["rows"] if r["layout"] == "raw"}
        raw2 = {r["robots"]: r for r in cost["rows"] if r["layout"] == "raw2"}
        if 1 in raw and 1 in raw2:
            extra = raw2[1]["total_us"] - raw[1]["total_us"]
            add(
                "cost of one extra router hop (reported)",
                f"+{extra:.0f} us per sample ({raw2[1]['total_us'] / raw[1]['total_us']:.2f}x)",
                True,
                "the raw hop, same run",
            )
    ros2 = _load("ros2")
    if ros2:
        p = ros2["paths"]
        ratio = p["ros2"]["p50_us"] / p["native"]["p50_us"]
        add("ROS 2 input path p50 within 1.3x native", f"{ratio:.2f}", ratio <= 1.3, "native")
    else:
        add("ROS 2 input path p50 within 1.3x native", "", None, "")
    scale = _load("fleet")
    fleet = [r for r in (scale or {}).get("rows", []) if r["robots"] == 200]
    if fleet:
        ok = [r["loss"] == 0 and r["p99_us"] < 5000 for r in fleet]
        add(
            "200 robots x 100 Hz: no loss, p99 < 5 ms, three runs in a row",
            ", ".join(f"loss {r['loss']} p99 {r['p99_us'] / 1000:.1f} ms" for r in fleet),
            len(fleet) >= 3 and all(ok),
            "1 robot's p99, same run",
        )
    else:
        add("200 robots x 100 Hz: no loss, p99 < 5 ms, three runs in a row", "", None, "")
    flood = _load("flood")
    if flood:
        quiet, flooded = flood["rows"]
        add(
            "10,000 bad messages/s leave odom at >= 95 Hz",
            f"{flooded['odom_hz']:.1f} Hz ({flooded['odom / no flood']:.2f} of no flood)",
            flooded["odom_hz"] >= 95,
            "no flood, same run",
        )
    else:
        add("10,000 bad messages/s leave odom at >= 95 Hz", "", None, "")
    offline = _load("offline")
    e2e = (offline or {}).get("end_to_end")
    if e2e:
        # judged on this process's CPU time (other programs on the cores stretch the wall
        # time); both shown, each against plain numpy's in the same run
        wall = e2e["replay_samples_per_s"]
        cpu = e2e.get("replay_cpu_samples_per_s", wall)
        base_cpu = e2e.get("baseline_cpu_samples_per_s", e2e["baseline_samples_per_s"])
        add(
            "replay of 10 M samples with covariance >= 5 M samples/s (CPU time)",
            f"{cpu / 1e6:.2f} M/s CPU ({cpu / base_cpu:.2f} of plain numpy), "
            f"{wall / 1e6:.2f} M/s wall ({wall / e2e['baseline_samples_per_s']:.2f}); "
            f"read {e2e['read_s']:.1f} s, write {e2e['write_s']:.1f} s",
            cpu >= 5e6,
            "plain numpy pose integration, same run",
        )
    else:
        add("replay of 10 M samples with covariance >= 5 M samples/s (CPU time)", "", None, "")
    return out


def main(argv=None) -> int:
    print(table(targets(), ["target", "figure", "baseline", ""]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Replay and evaluate all five MRCLAM Dataset 7 robots with each integration method.

    .venv/bin/python scripts/mrclam_table.py [--dataset ../shared/datasets/mrclam7]

Prints a Markdown table (the README's) and writes it as JSON next to the benchmarks' results.
Settings: the log holds velocity commands, so each one is held until the next sample
(speed_applies_to = next_interval), and gaps up to 2 s are bridged (the robot keeps driving under
its last command; the dataset's gaps reach 1.4 s).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from odos.odometry import LocalisationParameters, replay
from odos.trajectory import evaluate, interpolate_pose, read_pose_log, read_wheel_log

ROOT = Path(__file__).resolve().parent.parent


def run(dataset: Path) -> list[dict]:
    rows = []
    for n in range(1, 6):
        log = read_wheel_log(dataset / f"Robot{n}_Odometry.dat")
        gt = read_pose_log(dataset / f"Robot{n}_Groundtruth.dat")
        start = interpolate_pose(gt, log.t[:1])
        for method in ("euler", "rk2", "exact"):
            cfg = LocalisationParameters(
                integration_method=method,
                speed_applies_to="next_interval",
                max_gap=2.0,
                initial_x=float(start.x[0]),
                initial_y=float(start.y[0]),
                initial_yaw=float(start.theta[0]),
            )
            traj = replay(log, cfg, engine="batch")
            m, _, _ = evaluate(traj, gt)
            rows.append(
                {
                    "robot": n,
                    "method": method,
                    **m.as_dict(),
                    "rejected": traj.counters.get("rejected", 0),
                }
            )
    return rows


def markdown(rows: list[dict]) -> str:
    out = [
        "| robot | method | distance m | APE RMSE m | RPE m/m | error after 60 s m "
        "| 60 s windows m | final error % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['robot']} | {r['method']} | {r['distance_m']:.1f} | "
            f"{r['ape_rmse_m']:.3f} | {r['rpe_per_m']:.4f} | "
            f"{r['error_after_horizon_m']:.3f} | {r['windowed_error_after_horizon_m']:.3f} "
            f"| {r['final_error_percent']:.1f} |"
        )
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=str(ROOT.parent / "shared" / "datasets" / "mrclam7"))
    ap.add_argument("--json", default=str(ROOT / "bench" / "results" / "mrclam.json"))
    args = ap.parse_args()
    rows = run(Path(args.dataset))
    print(markdown(rows))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``odos calibrate LOG GROUND_TRUTH [LOG GROUND_TRUTH ...]``: the time offset, and
diff_drive_controller's multipliers (wheel logs; the two-step least squares) or the scale and
bias of v and w (body-twist logs) from a pose reference, fitted over one or several runs (each
on its own start), judged on held-out runs or the part not fitted, and written as a TOML that
``--params-file`` reads unchanged."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from ..calibration import (
    CalibrationError,
    Estimate,
    FitRun,
    calibrate_gyro,
    calibrate_twist_runs,
    calibrate_wheel_runs,
    estimate_time_offset,
    estimate_wheel_noise,
    refine_time_offset,
    requirements,
    twist_as_wheel_angles,
)
from ..config import add_config_arguments, flags_from_args
from ..odometry import format_defaults, replay, without_stray_stamps
from ..trajectory import WheelLog, evaluate, read_pose_log, read_wheel_log
from .common import CliError, check_fitted_kinematics, check_outputs, load, load_imu

#: Ground-truth file names in a folder of runs: NAME<suffix>.<ext> pairs with NAME<log suffix>.*
GT_SUFFIXES = ("_groundtruth", "_gt", ".gt", "-gt")
LOG_SUFFIXES = ("_odometry", "_wheels", "_odom", "")


def add_parsers(sub) -> None:
    needs = "\n".join(f"  {k:<11}{v}" for k, v in requirements().items())
    p = sub.add_parser(
        "calibrate",
        help="find the wheel multipliers, the wheel noise, the time offset and the gyro's scale "
        "and bias from ground truth, over one or several runs (also: calibrate umbmark, "
        "calibrate live)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos calibrate wheels.csv mocap.tum --fit-until 20% --out calib.toml\n"
        "  odos calibrate sq_cw.csv sq_cw.tum sq_ccw.csv sq_ccw.tum free.csv free.tum "
        "--hold-out free --out calib.toml\n"
        "  odos calibrate runs/            (NAME.csv with NAME_gt.tum, ...)\n"
        "  odos calibrate runs.txt         (one 'LOG GROUND_TRUTH' per line)\n"
        "then: odos replay wheels.csv --params-file calib.toml --out est.tum\n\n"
        f"what each parameter needs in the fitted part:\n{needs}",
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="LOG GROUND_TRUTH",
        help="pairs of a wheel log (t,ticks_r,ticks_l | t,phi_r,phi_l | t,wr,wl | t,v,w) and its "
        "reference (TUM, MRCLAM Groundtruth.dat or odos CSV); or one folder of pairs; or one "
        "list file with a pair per line",
    )
    p.add_argument(
        "--hold-out",
        action="append",
        default=[],
        metavar="RUN",
        help="a run (its log's path or name) only judged, never fitted; repeat for more",
    )
    p.add_argument(
        "--fit-until",
        default=None,
        metavar="S|P%",
        help="fit on the first S seconds or P percent of each fitted run (default: 20%% of a "
        "single run, whose rest is judged; all of each run when there are several)",
    )
    p.add_argument(
        "--offset",
        choices=["shared", "per-run"],
        default="shared",
        help="shared (default): one clock offset for every run, the fitted runs' mean (one "
        "robot, one clock); per-run: each fitted run on its own offset (the file gets the mean)",
    )
    p.add_argument(
        "--window",
        type=float,
        default=4.0,
        metavar="S",
        help="length of the fitting windows (default 4 s)",
    )
    p.add_argument(
        "--imu",
        metavar="GYRO",
        help="a gyro log whose scale and bias to fit too (with the first fitted run): t,gz CSV "
        "or a rosbag2 bag with sensor_msgs/Imu (a gz column of the wheel log is used without)",
    )
    p.add_argument("--out", default="calib.toml", help="TOML to write (default calib.toml)")
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="draw the first judged part: truth, before and after, and the errors",
    )
    add_config_arguments(p, ["kinematics", "localisation"], zenoh=False)
    p.set_defaults(func=run)


@dataclass
class Run:
    name: str
    log_path: str
    gt_path: str
    log: WheelLog
    truth: object
    held_out: bool
    fit_s: float = math.inf  # seconds of it fitted (0 when held out)
    offset: float = 0.0


def _fit_until(text: str, duration: float) -> float:
    try:
        value = float(text[:-1]) / 100 * duration if text.endswith("%") else float(text)
    except ValueError:
        raise CliError(f"--fit-until {text!r}: seconds (300) or a percentage (20%)") from None
    if not 0 < value <= duration * (1 + 1e-9):
        raise CliError(f"--fit-until {text}: must be within the {duration:.0f} s log")
    return min(value, duration)


def pairs_of(inputs: list[str]) -> list[tuple[str, str]]:
    """(log, ground truth) paths from the positional arguments: pairs, a folder, a list file."""
    if len(inputs) == 1:
        path = Path(inputs[0])
        if path.is_dir():
            return _folder_pairs(path)
        if path.is_file():
            return _list_pairs(path)
        raise CliError(f"{inputs[0]}: no such folder or list file")
    if len(inputs) % 2:
        raise CliError(
            f"{len(inputs)} files: give them in pairs, a log and its ground truth each "
            f"(or one folder, or one list file)"
        )
    return list(zip(inputs[::2], inputs[1::2], strict=True))


def _folder_pairs(folder: Path) -> list[tuple[str, str]]:
    files = sorted(p for p in folder.iterdir() if p.is_file())
    pairs = []
    for gt in files:
        stem = gt.name.rsplit(".", 1)[0] if "." in gt.name else gt.name
        for suffix in GT_SUFFIXES:
            if stem.lower().endswith(suffix):
                name = stem[: len(stem) - len(suffix)]
                break
        else:
            continue
        logs = [
            f
            for f in files
            if f != gt
            and any((f.name.rsplit(".", 1)[0]).lower() == (name + s).lower() for s in LOG_SUFFIXES)
        ]
        if len(logs) != 1:
            raise CliError(f"{gt}: {len(logs)} logs named {name}.* beside it; expected one")
        pairs.append((str(logs[0]), str(gt)))
    if not pairs:
        raise CliError(
            f"{folder}: no ground truth named NAME_gt.*, NAME.gt.* or NAME_Groundtruth.*"
        )
    return pairs


def _list_pairs(path: Path) -> list[tuple[str, str]]:
    pairs = []
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = "not text" if isinstance(exc, UnicodeDecodeError) else exc.strerror
        raise CliError(
            f"{path}: {reason}; give LOG GROUND_TRUTH pairs, a folder of them or a list file"
        ) from None
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 2:
            raise CliError(
                f"{path}:{n}: expected 'LOG GROUND_TRUTH' (a list file; or give the pairs "
                f"themselves), got {line[:60]!r}"
            )
        pairs.append(tuple(str(path.parent / p) for p in parts))
    if not pairs:
        raise CliError(f"{path}: no 'LOG GROUND_TRUTH' line")
    return pairs


def _read_runs(pairs, hold_out: list[str]) -> list[Run]:
    runs, names = [], set()
    for log_path, gt_path in pairs:
        log, truth = read_wheel_log(log_path), read_pose_log(gt_path)
        name = Path(log_path).stem
        name = log_path if name in names else name
        names.add(name)
        held = any(h in (name, log_path, Path(log_path).name) for h in hold_out)
        runs.append(Run(name, log_path, gt_path, log, truth, held))
    unknown = [h for h in hold_out if not any(h in (r.name, r.log_path) for r in runs)]
    if unknown:
        raise CliError(f"--hold-out {unknown[0]}: no such run ({', '.join(r.name for r in runs)})")
    if all(r.held_out for r in runs):
        raise CliError("--hold-out: every run is held out; nothing left to fit")
    kinds = {"twist" if r.log.kind == "twist" else "wheels" for r in runs}
    if len(kinds) > 1:
        raise CliError("the runs mix body-twist and wheel logs: calibrate them separately")
    return runs


#: a calibration is judged worse than none when its judged APE exceeds the nominal one by
#: this fraction and this much (m): below, the difference is the evaluation's own noise
WORSE_FRACTION, WORSE_M = 0.1, 0.001


def _made_worse(judged: list) -> str:
    """What says the calibration is worse than the nominal parameters on the parts it was not
    fitted to ("" if it is not, or nothing was judged): a calibration that bends good data is
    never written without saying so."""
    before = sum(row[3].ape_rmse_m for row in judged)
    after = sum(row[4].ape_rmse_m for row in judged)
    if after > before * (1 + WORSE_FRACTION) + WORSE_M:  # nothing judged: 0 > 0.001 is false
        return f"APE {before:.4f} m nominal -> {after:.4f} m calibrated"
    return ""


def _shifted(log: WheelLog, offset: float) -> WheelLog:
    return WheelLog(log.kind, log.t + offset, log.right, log.left, log.holds_commands)


def _combined(estimates: list[Estimate]) -> Estimate:
    """The inverse-variance mean of per-run estimates."""
    good = [e for e in estimates if e.std > 0]
    if not good:
        return estimates[0]
    w = np.array([1 / e.std**2 for e in good])
    return Estimate(float(np.sum(w * [e.value for e in good]) / w.sum()), float(w.sum() ** -0.5))


def run(args: argparse.Namespace) -> int:
    pairs = pairs_of(args.inputs)
    check_outputs(
        {"--out": args.out, "--plot": args.plot},
        [*args.inputs, *(p for pair in pairs for p in pair), args.imu, args.params_file],
    )
    runs = _read_runs(pairs, args.hold_out)
    settings = load(args).settings
    nominal, local = settings.kinematics, settings.localisation
    given = flags_from_args(args)
    for key, value in format_defaults(runs[0].log).items():  # a log of commands is read so
        if key not in given:
            name = key.split(".")[1]
            local = msgspec.structs.replace(local, **{name: type(getattr(local, name))(value)})
    for r in runs:  # the fit reads the samples a replay integrates: none stamped off its stream
        r.log, _, note = without_stray_stamps(r.log, local)
        if note:
            print(f"{r.log_path}: {note}")
    single = len(runs) == 1
    fit_text = args.fit_until or ("20%" if single else "100%")
    fitted = [r for r in runs if not r.held_out]
    for r in fitted:
        r.fit_s = _fit_until(fit_text, float(r.log.t[-1] - r.log.t[0]))
    skipped: dict[str, str] = {}
    # -- the clock offset: each fitted run's own, then shared (or kept per run)
    found: dict[str, float] = {}
    reasons = []
    for r in fitted:
        try:
            found[r.name] = estimate_time_offset(r.log, r.truth, nominal, until_s=r.fit_s)
        except CalibrationError as exc:
            reasons.append(f"{r.name}: {exc}" if not single else str(exc))
    if found:
        weights = {r.name: min(r.fit_s, float(np.ptp(r.log.t))) for r in fitted}
        shared = sum(found[n] * weights[n] for n in found) / sum(weights[n] for n in found)
    else:
        shared = local.time_offset
        skipped["time_offset"] = f"{reasons[0]}; {local.time_offset:+g} s kept"
    for r in runs:
        own = found.get(r.name, shared)
        r.offset = own if args.offset == "per-run" and not r.held_out else shared
    fit_runs = [FitRun(_shifted(r.log, r.offset), r.truth, r.fit_s) for r in fitted]
    twist_log = runs[0].log.kind == "twist"
    cal, twist, gyro, noise = None, {}, {}, None
    if not twist_log:
        cal = calibrate_wheel_runs(fit_runs, nominal, window_s=args.window)
        if found and "separation" not in cal.skipped:  # the offset again, the wheels known
            kin = cal.kinematics(nominal)
            found = {
                r.name: refine_time_offset(r.log, r.truth, kin, found[r.name], r.fit_s)
                for r in fitted
                if r.name in found
            }
            weights = {r.name: min(r.fit_s, float(np.ptp(r.log.t))) for r in fitted}
            shared = sum(found[n] * weights[n] for n in found) / sum(weights[n] for n in found)
            for r in runs:
                own = found.get(r.name, shared)
                r.offset = own if args.offset == "per-run" and not r.held_out else shared
            fit_runs = [FitRun(_shifted(r.log, r.offset), r.truth, r.fit_s) for r in fitted]
            cal = calibrate_wheel_runs(fit_runs, nominal, window_s=args.window)
        skipped.update(cal.skipped)
    else:
        twist, why = calibrate_twist_runs(
            fit_runs, msgspec.structs.replace(local, time_offset=0.0), window_s=args.window
        )
        skipped.update(why)
        if len(why) == 2:
            raise CalibrationError(next(iter(why.values())))
    calibrated = cal.kinematics(nominal) if cal is not None else nominal
    terms = {k: e.value for k, e in twist.items()}
    # -- wheel noise, per fitted run on the calibrated model, combined
    per_run_noise, noise_reason = [], None
    for r, fr in zip(fitted, fit_runs, strict=True):
        try:
            if twist_log:
                wheels = twist_as_wheel_angles(
                    r.log, msgspec.structs.replace(local, time_offset=r.offset, **terms), nominal
                )
                per_run_noise.append(estimate_wheel_noise(wheels, r.truth, nominal, r.fit_s))
            else:
                per_run_noise.append(estimate_wheel_noise(fr.log, r.truth, calibrated, r.fit_s))
        except CalibrationError as exc:
            noise_reason = noise_reason or str(exc)
    if per_run_noise:
        noise = {
            "kr": _combined([n.kr for n in per_run_noise]),
            "kl": _combined([n.kl for n in per_run_noise]),
        }
    else:
        skipped["noise"] = noise_reason or "no run to measure it on"
    # -- the gyro, with the first fitted run
    imu = load_imu(args.imu) if args.imu else fitted[0].log.imu
    if imu is not None:
        try:
            gyro = calibrate_gyro(
                imu,
                fitted[0].truth,
                fitted[0].fit_s,
                window_s=args.window,
                time_offset=fitted[0].offset,
            )
        except CalibrationError as exc:
            skipped["gyro"] = str(exc)
    # -- the table: every run, or a single run's fitted part and the rest
    rows = []
    for r in runs:
        parts = [(r.held_out and "held out" or "fitted", r.log)]
        if not r.held_out and r.fit_s < float(np.ptp(r.log.t)):
            cut = r.log.t < r.log.t[0] + r.fit_s
            parts = [
                ("fitted", WheelLog(r.log.kind, r.log.t[cut], r.log.right[cut], r.log.left[cut])),
                (
                    "judged",
                    WheelLog(r.log.kind, r.log.t[~cut], r.log.right[~cut], r.log.left[~cut]),
                ),
            ]
        for role, part in parts:
            if len(part.t) < 2:
                continue
            before, est_before, _ = evaluate(replay(part, local, nominal), r.truth)
            after_local = msgspec.structs.replace(local, time_offset=r.offset, **terms)
            after, est_after, _ = evaluate(replay(part, after_local, calibrated), r.truth)
            rows.append((r, role, part, before, after, est_before, est_after))
    offsets = ", ".join(f"{n} {v:+.4f}" for n, v in found.items())
    mode = (
        "per run"
        if args.offset == "per-run" and len(fitted) > 1
        else ("shared by the fitted runs" if len(fitted) > 1 else "")
    )
    print(
        f"{'time_offset':<31} {shared:+.4f} s  (add to the log's stamps"
        + (f"; {mode}: {offsets}" if mode else "")
        + ")"
    )
    mult = (
        ()
        if cal is None
        else (
            ("right_wheel_radius_multiplier", cal.right_wheel_radius_multiplier),
            ("left_wheel_radius_multiplier", cal.left_wheel_radius_multiplier),
            ("wheel_separation_multiplier", cal.wheel_separation_multiplier),
        )
    )
    for name, e in mult:
        print(f"{name:<31} {e.value:.6f}  +- {e.std:.6f}")
    for name, e in [*twist.items(), *gyro.items()]:
        print(f"{name:<31} {e.value:+.6f}  +- {e.std:.6f}")
    # an estimate not above its own uncertainty (a noise-free log gave 4e-32) means noise below
    # what the reference resolves: the configured value stays (a covariance of nothing would
    # claim certainty no robot has)
    noise_rows = list(noise.items()) if noise else []
    for name, e in noise_rows:
        if resolved(e):
            print(f"{name:<31} {e.value:.3e}  +- {e.std:.1e} rad^2/rad (wheel noise)")
        else:
            print(f"{name:<31} below what the reference resolves: {getattr(local, name):g} kept")
    for name, why in skipped.items():
        print(f"skipped {name}: {why}")
    if cal is not None:
        print(
            f"condition number {cal.condition_number:.2f} over {cal.windows} windows of "
            f"{args.window:g} s in {cal.fit_until_s:.0f} s fitted ({len(fitted)} run"
            f"{'s' if len(fitted) > 1 else ''}); +- from {cal.clusters} independent 1 s clusters"
        )
    print(
        f"\n{'run':<20} {'part':<9} {'s':>6}  {'APE m nominal -> calibrated':>28}  "
        f"{'final m nominal -> calibrated':>30}"
    )
    for r, role, part, before, after, _, _ in rows:
        print(
            f"{r.name[:20]:<20} {role:<9} {float(np.ptp(part.t)):>6.0f}  "
            f"{before.ape_rmse_m:>12.4f} -> {after.ape_rmse_m:<12.4f}  "
            f"{before.final_error_m:>13.4f} -> {after.final_error_m:<13.4f}"
        )
    fit_worse = _made_worse([row for row in rows if row[1] == "fitted"])
    if fit_worse:  # a failed fit, not a fit the judged part disagrees with: never written
        raise CliError(
            f"the calibrated kinematics are worse than the nominal ones on the very part they "
            f"were fitted to ({fit_worse}): this motion does not tell the time offset from the "
            f"wheel radii; fit more of the log (--fit-until) or drive straights and turns both "
            f"ways; {args.out} not written"
        )
    judged = [row for row in rows if row[1] != "fitted"]
    if single and judged:
        _, _, part, before, after, _, _ = judged[0]
        print(
            f"on the other {float(np.ptp(part.t)):.0f} s: APE {before.ape_rmse_m:.4f} m -> "
            f"{after.ape_rmse_m:.4f} m, RPE {before.rpe_per_m:.4f} -> {after.rpe_per_m:.4f} m/m"
        )
    worse = _made_worse(judged)
    if worse:  # written all the same (a gyro fit may be right where the wheels' is not): said
        print(
            f"warning: the calibrated kinematics make the judged error worse ({worse}): check "
            f"the ground truth's stamps against the log's and --fit-until before using "
            f"{args.out}"
        )
    check_fitted_kinematics({name: float(e.value) for name, e in mult}, args.out)
    write_toml(args, runs, shared, mode, mult, twist, gyro, noise_rows, skipped, judged)
    if args.plot:
        from ..plotting import plot_calibration

        r, role, part, _, _, est_before, est_after = (judged or rows)[0]
        plot_calibration(
            est_before,
            est_after,
            r.truth,
            args.plot,
            title=f"{Path(r.log_path).name}: {'the part not fitted' if judged else role}",
        )
        print(f"plot written to {args.plot}")
    print(f"written to {args.out} (use it with --params-file)")
    return 0


#: rad^2/rad: a wheel noise below this is none any encoder or reference resolves
NOISE_FLOOR = 1e-12


def resolved(e) -> bool:
    """Whether a wheel-noise estimate says more than "below what the reference resolves": above
    its own uncertainty and the floor."""
    return e.value > max(e.std, NOISE_FLOOR)


def write_toml(args, runs, offset, mode, mult, twist, gyro, noise_rows, skipped, judged) -> None:
    fitted = [r.name for r in runs if not r.held_out]
    held = [r.name for r in runs if r.held_out]
    lines = [
        "# odos calibrate "
        + " ".join([*args.inputs, *(f"--hold-out {h}" for h in args.hold_out)])
        + (f" --fit-until {args.fit_until}" if args.fit_until else ""),
        f"# fitted: {', '.join(fitted)}" + (f"; held out: {', '.join(held)}" if held else ""),
    ]
    lines += [
        f"# judged {r.name} ({role}): APE {b.ape_rmse_m:.4f} m -> {a.ape_rmse_m:.4f} m"
        for r, role, _, b, a, _, _ in judged
    ]
    lines += [f"# skipped {name}: {why}" for name, why in skipped.items()]
    if mult:
        lines.append(
            "# +-: standard errors from a sandwich over 1 s clusters of the residual (overlapping "
            "windows and correlated residuals counted)"
        )
    lines += ["", "[localisation]", f"time_offset = {offset!r}" + (f"  # {mode}" if mode else "")]
    lines += [
        f"{name} = {float(e.value)!r}  # +- {float(e.std):.2g}"
        for name, e in [*twist.items(), *gyro.items()]
    ]
    if gyro:  # a calibrated scale: the filter may trust the gyro in turns
        lines.append("gyro_scale_std = 0.0")
    lines += [
        f"{name} = {float(e.value)!r}  # +- {float(e.std):.2g}, rad^2/rad"
        for name, e in noise_rows
        if resolved(e)
    ]
    if mult:
        lines += ["", "[kinematics]"]
    lines += [f"{name} = {float(e.value)!r}  # +- {float(e.std):.2g}" for name, e in mult]
    Path(args.out).write_text("\n".join(lines) + "\n")

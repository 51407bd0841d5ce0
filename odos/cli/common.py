"""What the odos subcommands share: their parser shape and a client session."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

import zenoh

from schemas import INFO_ALL, Codec, NodeInfo, info_key

from ..config import LoadedConfig, OdosError, add_config_arguments, config_from_args
from ..ros2 import qos_of_topic
from ..runtime import open_session as _open
from ..runtime import zenoh_reason
from ..runtime.processes import tls_refusal_hint


class CliError(OdosError):
    """A one-line error that tells the user what to do; the command exits 2."""


def positive_number(text: str) -> float:
    """An argparse type: a finite number > 0 (a duration, a rate; NaN and infinity are not)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number > 0")
    return value


def check_outputs(outputs: Mapping[str, str | None], inputs: Iterable[str | None]) -> None:
    """Refuse, before any work is done, an output that would destroy an input (a replay's
    --out naming its own log: the log is read while it is overwritten) or that cannot be
    written. ``outputs`` maps each flag to its path (None: not given)."""
    sources = [Path(p) for p in inputs if p]
    seen: dict[Path, str] = {}
    for flag, path in outputs.items():
        if not path:
            continue
        out = Path(path)
        if out.is_dir():
            raise CliError(f"{flag} {path}: is a directory; give a file name")
        parent = out.parent
        if not parent.is_dir():
            raise CliError(f"{flag} {path}: the directory {parent} does not exist")
        if not os.access(parent, os.W_OK):
            raise CliError(f"{flag} {path}: the directory {parent} is not writable")
        for source in sources:
            if _same_file(out, source):
                raise CliError(
                    f"{flag} {path}: is the input {source}; writing it would destroy it, "
                    f"give another file"
                )
        resolved = out.resolve()
        if resolved in seen:
            raise CliError(f"{flag} {path}: is also {seen[resolved]}; give each its own file")
        seen[resolved] = flag


def check_fitted_kinematics(values: Mapping[str, float], out: str) -> None:
    """A fit's kinematics (the multipliers odos calibrate and umbmark write), checked against
    the ranges the services hold them to before anything is written: a failed fit written
    would stop every service that reads the file."""
    import msgspec

    from ..odometry.parameters import KinematicsParameters, checked

    for key, value in values.items():  # one at a time: the refusal names its key
        try:
            checked(KinematicsParameters, **{key: value})
        except msgspec.ValidationError as exc:
            raise CliError(
                f"the fit gives kinematics.{key} = {value!r}, outside what a calibration "
                f"corrects ({exc}): the runs do not fit this robot's nominal kinematics (a "
                f"square or a log of another robot, a --side that is not the square's); {out} "
                f"not written"
            ) from None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)  # a link or another spelling of the same file
    except OSError:  # one of them does not exist (yet)
        return a.resolve() == b.resolve()


def add_zenoh(parser: argparse.ArgumentParser, sections=()) -> None:
    add_config_arguments(parser, list(sections))


def load(args: argparse.Namespace) -> LoadedConfig:
    return config_from_args(args)  # a ConfigError names the key; main prints it


def client_session(loaded: LoadedConfig) -> zenoh.Session:
    for key, flag in (("zenoh.listen", "-l/--listen"), ("zenoh.mode", "-m/--mode")):
        if loaded.source_of(key).startswith("flag"):  # said, and would be ignored: refuse
            raise CliError(
                f"{flag}: a command-line tool is a client of the router and "
                f"neither listens nor changes mode; give the router with -e ENDPOINT"
            )
    try:
        # a command-line tool is a client of the router and never listens itself
        return _open(loaded.settings.zenoh, mode="client", listen=[])
    except OdosError:
        raise
    except Exception as exc:
        where = ",".join(loaded.settings.zenoh.connect)
        if hint := tls_refusal_hint(loaded.settings.zenoh.connect):
            raise CliError(f"cannot join the Zenoh router at {where}: {hint}") from None
        raise CliError(
            f"cannot reach the Zenoh router at {where}"
            f" ({zenoh_reason(exc)}); start one with `odos router` or pass -e "
            f"ENDPOINT"
        ) from None


def progress(iterable=None, total=None, desc: str = "", unit: str = "it"):
    """A progress bar on a terminal (tqdm), silent otherwise."""
    from tqdm import tqdm

    return tqdm(
        iterable, total=total, desc=desc, unit=unit, disable=not sys.stderr.isatty(), leave=False
    )


def collect_nodes(session: zenoh.Session, timeout: float) -> list[NodeInfo]:
    """Every live service's NodeInfo (counters, parameters, endpoints), from its info queryable."""
    codec = Codec(NodeInfo)
    out = []
    # every service answers, not only the best match (Zenoh's default query target)
    for reply in session.get(
        INFO_ALL,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=timeout,
    ):
        if reply.ok is not None:
            try:
                info = codec.decode(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            # an answer counts only for the instance its key names (a stranger's is not it)
            if info_key(info.ns, info.service, info.instance) == str(reply.ok.key_expr):
                out.append(info)
    return sorted(out, key=lambda n: (n.ns, n.service, n.instance))


def latched_keys(session: zenoh.Session, key_expr: str) -> list[str]:
    """The transient-local keys (tf_static) a key expression covers, for tools that must get
    their latched value by query, as a ROS subscriber with TRANSIENT_LOCAL does. Only a
    wildcard needs the services asked which keys they serve."""
    if qos_of_topic(key_expr).transient_local:
        return [key_expr]
    if "*" not in key_expr and "$" not in key_expr:
        return []
    ke = zenoh.KeyExpr(key_expr)
    return sorted(
        {
            key
            for info in collect_nodes(session, 1.0)
            for key in info.endpoints.get("serves", {})
            if qos_of_topic(key).transient_local and ke.intersects(zenoh.KeyExpr(key))
        }
    )


def load_imu(path: str):
    """A gyro log for --imu: a t,gz CSV (or a wheel CSV's gz column), or a rosbag2 bag (folder
    or .mcap) with sensor_msgs/Imu."""
    from pathlib import Path

    from ..bag import BagError, read_imu_bag
    from ..trajectory import LogFormatError, read_imu_log

    p = Path(path)
    try:
        if p.is_dir() or p.suffix == ".mcap":
            return read_imu_bag(p)
        return read_imu_log(p)
    except (BagError, LogFormatError) as exc:
        raise CliError(f"--imu: {exc}") from None

"""No traceback from any command for any user input (issue 24): every command the parser has
(walked from the parser, not a hand list) given a wrong file type, a binary file, a folder, a
missing file, a bad endpoint and a taken log dir answers with one line and exit 2. No command
here reaches a router: the endpoint given is refused before any session opens."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from conftest import free_port

from odos.cli.main import build_parser, main

BAD_ENDPOINT = "127.0.0.1:7447"  # without tcp/: the mistake users make


def leaf_parsers(parser: argparse.ArgumentParser, prefix=()):
    """(command words, its parser) for every command that runs."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix, parser
        return
    for name, sub in subs[0].choices.items():
        yield from leaf_parsers(sub, (*prefix, name))


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    (d / "README.md").write_text("# not a log\n\nsome words, and more words\n")
    (d / "binary.dat").write_bytes(bytes(range(256)) * 4)
    (d / "folder").mkdir()
    return {
        "wrong file type": str(d / "README.md"),
        "binary file": str(d / "binary.dat"),
        "folder": str(d / "folder"),
        "missing file": str(d / "missing.csv"),
    }


def argv_for(words, parser, value: str, tmp) -> list[str]:
    argv = list(words)
    for action in parser._actions:
        if action.option_strings or action.dest in ("help",):
            continue
        if action.type in (float, int):
            argv.append("1")
        elif action.nargs in ("*", "+") or action.nargs is None:
            argv.append(value)
    if words == ("up",):  # never starts anything: its log dir is taken by a file
        return ["up", "--log-dir", value if not value.endswith("folder") else str(tmp)]
    if words == ("certs",):  # writes into a folder of its own, never the shared one
        argv[-1] = str(tmp / "certs" / "x")
    if any(o in parser._option_string_actions for o in ("-e", "--connect")):
        argv += ["-e", BAD_ENDPOINT]
    return argv


def test_every_command_answers_bad_input_with_one_line(inputs, tmp_path, capsys):
    parser = build_parser()
    commands = list(leaf_parsers(parser))
    assert len(commands) > 25  # the walk found the commands
    readme = inputs["wrong file type"]
    for words, sub in commands:
        if words == ("router",):
            cases = {"bad endpoint": ["router", "-l", BAD_ENDPOINT]}
        elif words == ("up",):
            cases = {
                "taken log dir": ["up", "--log-dir", readme],
                "bad endpoint": ["up", "--no-router", "-e", BAD_ENDPOINT],
            }
        else:
            cases = {what: argv_for(words, sub, v, tmp_path) for what, v in inputs.items()}
        for what, argv in cases.items():
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse's own one-line refusal
                code = exc.code
            except BaseException as exc:  # the bug this test exists for
                pytest.fail(f"odos {' '.join(argv)} ({what}): {type(exc).__name__}: {exc}")
            err = capsys.readouterr().err
            if code == 0:
                continue  # e.g. certs into a new folder, or --help-like commands
            lines = err.strip().splitlines()
            assert code in (1, 2), (argv, code, err)
            assert lines and "Traceback" not in err, (argv, err)
            assert ".rs:" not in err and "Json5Err" not in err, (argv, err)
            assert len(lines) == 1 or argv[0] == "up", (argv, err)


def test_a_bad_endpoint_says_what_to_type(capsys):
    assert main(["nodes", "-e", BAD_ENDPOINT]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "odos nodes: error: zenoh.connect (-e): '127.0.0.1:7447' is not a Zenoh endpoint; "
        "write <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
    )


def test_a_routers_bad_endpoint_is_named_by_its_own_key(capsys):
    """router.connect (the routers it joins) was called zenoh.connect (-e) in the refusal,
    a key the user had not set."""
    with pytest.raises(SystemExit) as stop:
        main(["router", "-l", "tcp/127.0.0.1:7447", "--router.connect", BAD_ENDPOINT])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "odos router: error: router.connect: '127.0.0.1:7447' is not a Zenoh "
        "endpoint; write <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
    )


def test_a_taken_log_dir_is_one_line(inputs, capsys):
    assert main(["up", "--log-dir", inputs["wrong file type"]]) in (1, 2)
    err = capsys.readouterr().err
    assert "--log-dir" in err and "FileExistsError" not in err and "Traceback" not in err


def test_eval_json_is_strict_json_with_null_for_what_does_not_exist(tmp_path, capsys):
    t = np.arange(0.0, 10.0, 0.1)  # 10 s: no error after the 60 s horizon exists
    rows = "\n".join(f"{x:.1f} {x * 0.1:.4f} 0 0 0 0 0 1" for x in t)
    (tmp_path / "est.tum").write_text(rows + "\n")
    (tmp_path / "gt.tum").write_text(rows + "\n")
    assert main(["eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum"), "--json"]) == 0
    text = capsys.readouterr().out

    def refuse(name):
        raise ValueError(f"{name} is not JSON")

    metrics = json.loads(text, parse_constant=refuse)
    assert metrics["error_after_horizon_m"] is None
    assert metrics["ape_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert all(v is None or not isinstance(v, float) or math.isfinite(v) for v in metrics.values())


def test_replay_imu_turns_the_fusion_on_or_refuses_saying_how(tmp_path, capsys):
    t = np.arange(0.0, 5.0, 0.01)
    (tmp_path / "wheels.csv").write_text("t,wr,wl\n" + "".join(f"{x:.2f},4.2,3.8\n" for x in t))
    (tmp_path / "gyro.csv").write_text("t,gz\n" + "".join(f"{x:.3f},0.42\n" for x in t))
    base = ["replay", str(tmp_path / "wheels.csv"), "--imu", str(tmp_path / "gyro.csv")]
    assert main([*base, "--out", str(tmp_path / "fused.tum")]) == 0
    out = capsys.readouterr().out
    assert "--imu: localisation.imu_fusion=gyro" in out and "gyro over" in out
    refused = main([*base, "--out", str(tmp_path / "x.tum"), "-p", "localisation.imu_fusion=off"])
    assert refused == 2
    err = capsys.readouterr().err
    assert "--imu" in err and "drop one (--imu turns the gyro fusion on)" in err
    assert not (tmp_path / "x.tum").exists()


def test_readme_table_and_odos_help_list_every_command_of_the_parser():
    from conftest import odos_cli

    from odos.cli.main import leaf_commands

    root = __import__("pathlib").Path(__file__).resolve().parents[2]
    readme = (root / "README.md").read_text()
    table = readme[readme.index("## Commands") :].split("\n\n")[1]
    rows = [line for line in table.splitlines() if line.startswith("| `odos ")]
    commands = [" ".join(words) for words in leaf_commands(build_parser())]

    def row_of(command: str) -> list[str]:
        head = f"| `odos {command}"
        return [r for r in rows if r.startswith(head) and r[len(head)] in " `"]

    missing = [c for c in commands if not row_of(c)]
    assert not missing, f"README's command table lacks {missing}"
    # and every row is a command the parser has
    assert all(any(row in row_of(c) for c in commands) for row in rows)
    help_text = odos_cli("--help").stdout
    listed = help_text[help_text.index("commands: ") :].split("\n")[0]
    assert [c.strip() for c in listed[len("commands: ") :].split(",")] == commands


def _every_command():
    return [list(words) for words, _ in leaf_parsers(build_parser())] + [["calibrate", "umbmark"]]


@pytest.mark.parametrize("command", _every_command(), ids=" ".join)
def test_every_command_has_help_with_an_example(command, capsys, monkeypatch):
    """``odos COMMAND --help`` through main() itself, in this process (one process per command
    cost the suite 10 CPU-s; tests/system/test_tools.py runs one as a process), without the
    developer's ODOS_* variables (they would show as defaults)."""
    for name in [k for k in os.environ if k.startswith("ODOS_")]:
        monkeypatch.delenv(name)
    with pytest.raises(SystemExit) as stopped:
        main([*command, "--help"])
    assert stopped.value.code in (0, None)
    assert "example" in capsys.readouterr().out


def _wheels_and_truth(tmp_path):
    t = np.arange(0.0, 5.0, 0.01)
    wheels = tmp_path / "wheels.csv"
    wheels.write_text("t,wr,wl\n" + "".join(f"{x:.2f},4.2,3.8\n" for x in t))
    truth = tmp_path / "gt.tum"
    truth.write_text("".join(f"{x:.2f} {0.2 * x:.4f} 0 0 0 0 0 1\n" for x in t))
    return wheels, truth


def test_an_output_that_is_an_input_is_refused_before_any_work_and_the_input_kept(tmp_path, capsys):
    """An output naming its own input (a replay's --out its log: a large .npz was read while
    overwritten, a bus error and an empty file), a missing folder, a folder, two outputs on
    one file, a full disk: one line and exit 2, the inputs unchanged."""
    wheels, truth = _wheels_and_truth(tmp_path)
    before = {p: p.read_bytes() for p in (wheels, truth)}
    (tmp_path / "link.csv").symlink_to(wheels)
    cases = {
        ("replay", str(wheels), "--out", str(tmp_path / "link.csv")): "is the input",
        ("replay", str(wheels), "--out", str(tmp_path / "no" / "est.tum")): "does not exist",
        ("replay", str(wheels), "--out", str(tmp_path)): "must end in",
        ("eval", str(truth), str(truth), "--export-gt", str(truth)): "is the input",
        ("eval", str(truth), str(truth), "--plot", str(tmp_path / "no" / "p.png")): "does not",
        ("calibrate", str(wheels), str(truth), "--out", str(wheels)): "is the input",
        (
            "calibrate",
            str(wheels),
            str(truth),
            "--out",
            str(tmp_path / "c.toml"),
            "--plot",
            str(tmp_path / "c.toml"),
        ): "is also --out",
    }
    for argv, said in cases.items():
        assert main(list(argv)) == 2, argv
        err = capsys.readouterr().err.strip()
        assert said in err and len(err.splitlines()) == 1 and "Traceback" not in err, (argv, err)
    assert {p: p.read_bytes() for p in before} == before
    if os.path.exists("/dev/full"):  # a full disk while writing: one line too
        (tmp_path / "full.tum").symlink_to("/dev/full")
        assert main(["replay", str(wheels), "--out", str(tmp_path / "full.tum")]) == 2
        err = capsys.readouterr().err.strip()
        assert "No space left on device" in err and len(err.splitlines()) == 1


def test_an_infinite_or_nan_parameter_stops_the_command_naming_key_value_and_origin(
    tmp_path, capsys, monkeypatch
):
    """A range such as wheel_radius > 0 let an infinity through (a traceback later), and an
    initial pose of NaN made every pose NaN with "0 rejected"."""
    wheels, _ = _wheels_and_truth(tmp_path)
    out = str(tmp_path / "est.tum")
    (tmp_path / "p.toml").write_text("[kinematics]\nwheel_radius = inf\n")
    cases = [
        (["-p", "kinematics.wheel_radius=inf"], "kinematics.wheel_radius", "inf", "flag"),
        (["--initial-yaw=-inf"], "localisation.initial_yaw", "-inf", "flag"),
        (["--params-file", str(tmp_path / "p.toml")], "kinematics.wheel_radius", "inf", "file"),
    ]
    for extra, key, value, origin in cases:
        assert main(["replay", str(wheels), "--out", out, *extra]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert f"{key}: must be a finite number, got {value}" in err and origin in err, err
    # a value no robot has: millimetres for metres, a multiplier no calibration makes
    for extra, key, value in (
        (["-p", "kinematics.wheel_radius=50.5"], "kinematics.wheel_radius", "50.5"),
        (["--wheel-separation=190"], "kinematics.wheel_separation", "190"),
        (["-p", "kinematics.left_wheel_radius_multiplier=3"], "left_wheel_radius_multiplier", "3"),
    ):
        assert main(["replay", str(wheels), "--out", out, *extra]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert key in err and f"got '{value}'" in err and len(err.splitlines()) == 1, err
    monkeypatch.setenv("ODOS_LOCALISATION_INITIAL_X", "nan")
    assert main(["replay", str(wheels), "--out", out]) == 2
    err = capsys.readouterr().err
    assert "localisation.initial_x: must be a finite number, got nan" in err
    assert "ODOS_LOCALISATION_INITIAL_X" in err and not os.path.exists(out)


def test_an_empty_or_non_finite_pose_log_is_one_line_naming_the_pose(tmp_path, capsys):
    wheels, truth = _wheels_and_truth(tmp_path)
    (tmp_path / "empty.tum").write_text("")
    rows = truth.read_text().splitlines()
    rows[3] = rows[3].replace(f" {rows[3].split()[1]} ", " nan ", 1)
    (tmp_path / "nan.tum").write_text("\n".join(rows) + "\n")
    for argv, said in (
        (["eval", str(truth), str(tmp_path / "empty.tum")], "empty.tum: no poses in it"),
        (["eval", str(tmp_path / "nan.tum"), str(truth)], "nan.tum: pose 4 has x = nan"),
        (
            ["calibrate", str(wheels), str(tmp_path / "nan.tum"), "--out", str(tmp_path / "c")],
            "pose 4 has x = nan",
        ),
        (
            [
                "replay",
                str(wheels),
                "--out",
                str(tmp_path / "e.tum"),
                "--initial-from",
                str(tmp_path / "empty.tum"),
            ],
            "no poses in it",
        ),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert said in err and len(err.splitlines()) == 1, (argv, err)


def test_a_log_with_no_samples_and_a_rate_or_horizon_that_is_no_number_are_one_line(
    tmp_path, capsys
):
    """calibrate on a header-only wheel log was an IndexError, replay of it "0 poses" with exit
    0; eval --horizon=-5 an IndexError, nan a numpy error; play --rate nan passed."""
    wheels, truth = _wheels_and_truth(tmp_path)
    (tmp_path / "header.csv").write_text("t,wr,wl\n")
    (tmp_path / "gz.csv").write_text("t,gz\n")
    out = str(tmp_path / "e.tum")
    for argv, said in (
        (["replay", str(tmp_path / "header.csv"), "--out", out], "header.csv: no samples in it"),
        (["calibrate", str(tmp_path / "header.csv"), str(truth)], "no samples in it"),
        (["replay", str(wheels), "--imu", str(tmp_path / "gz.csv"), "--out", out], "no gyro"),
        (["eval", str(truth), str(truth), "--horizon=-5"], "'-5': must be a finite number > 0"),
        (["eval", str(truth), str(truth), "--horizon=nan"], "'nan': must be a finite number"),
        (["play", str(tmp_path), "--rate", "inf"], "'inf': must be a finite number > 0"),
    ):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own refusal of a flag's value
            code = exc.code
        assert code == 2, argv
        err = capsys.readouterr().err.strip()
        assert said in err and len(err.splitlines()) == 1, (argv, err)
    assert not os.path.exists(out)


def test_bag_info_on_a_broken_bag_is_one_line(tmp_path, capsys):
    """A garbage or empty metadata.yaml and a truncated .mcap were rosbags tracebacks under
    `odos bag info` (replay, plot and play already said it in one line)."""
    from odos.bag import BagWriter

    good = tmp_path / "good"
    bag = BagWriter(good)
    bag.write("puzzlebot/odom_x", "std_msgs/msg/Float32", 1, {"data": 1.0})
    bag.close()
    broken = {
        "garbage metadata": ("metadata.yaml", b"{[: not yaml\n  - x: [\n"),
        "empty metadata": ("metadata.yaml", b""),
    }
    for name, (file, content) in broken.items():
        d = tmp_path / name.replace(" ", "_")
        d.mkdir()
        (d / file).write_bytes(content)
        assert main(["bag", "info", str(d)]) == 2, name
        err = capsys.readouterr().err.strip()
        assert "cannot read the bag" in err and len(err.splitlines()) == 1, (name, err)
    mcap = next(good.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: len(mcap.read_bytes()) // 2])  # truncated
    code = main(["bag", "info", str(good)])
    err = capsys.readouterr().err.strip()
    assert code in (0, 2) and "Traceback" not in err and len(err.splitlines()) <= 1, err


def test_pose_logs_out_of_time_order_or_with_no_rotation_are_refused_naming_the_pose(
    tmp_path, capsys
):
    """eval paired an estimate stamped 0, 1, 0.5 by searching sorted stamps (APE 0.87 m over
    "0.5 s", exit 0) and took a quaternion (0, 0, 0, 5) or (0, 0, 0, 0) as a heading; a pose
    log must be in time order and its quaternions rotations (tf2's tolerance)."""
    _, truth = _wheels_and_truth(tmp_path)
    rows = truth.read_text().splitlines()
    swapped = rows[:4] + [rows[5], rows[4]] + rows[6:]
    (tmp_path / "swapped.tum").write_text("\n".join(swapped) + "\n")
    cells = rows[2].split()
    for name, q in (("scaled", "0 0 0 5"), ("zero", "0 0 0 0")):
        bad = [*rows[:2], " ".join(cells[:4] + q.split()), *rows[3:]]
        (tmp_path / f"{name}.tum").write_text("\n".join(bad) + "\n")
    for argv, said in (
        (["eval", str(tmp_path / "swapped.tum"), str(truth)], "swapped.tum: pose 6 at t ="),
        (["eval", str(truth), str(tmp_path / "swapped.tum")], "must be in time order"),
        (["eval", str(tmp_path / "scaled.tum"), str(truth)], "pose 3 has a quaternion of norm 5"),
        (["eval", str(tmp_path / "zero.tum"), str(truth)], "pose 3 has a quaternion of norm 0"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert said in err and len(err.splitlines()) == 1, (argv, err)


def test_a_log_with_a_byte_order_mark_is_read(tmp_path, capsys):
    """A spreadsheet's UTF-8 export starts with a BOM: its header was 'none of t,wr,wl'."""
    plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
    body = "t,wr,wl\n" + "".join(f"{k * 0.01:.2f},4.2,3.8\n" for k in range(50))
    plain.write_text(body)
    bom.write_bytes(b"\xef\xbb\xbf" + body.encode())
    for log in (plain, bom):
        assert main(["replay", str(log), "--out", str(tmp_path / f"{log.stem}.tum")]) == 0
    capsys.readouterr()
    assert (tmp_path / "bom.tum").read_text() == (tmp_path / "plain.tum").read_text()


def test_a_wheel_log_where_a_pose_log_belongs_says_so_and_how_to_replay_it(tmp_path, capsys):
    """odos plot or eval given the wheel log itself (an outside tester's: "3 cells, expected 8
    (t,x,y,z,qx,qy,qz,qw): column 4 missing", also for a header-only wheel log) names what it
    is and the command that makes poses of it."""
    wheels, truth = _wheels_and_truth(tmp_path)
    header_only = tmp_path / "header_only.csv"
    header_only.write_text("t,wr,wl,gz\n")
    for argv, log in (
        (["plot", str(wheels), "--out", str(tmp_path / "p.png")], wheels),
        (["plot", str(header_only), "--out", str(tmp_path / "q.png")], header_only),
        (["eval", str(wheels), str(truth)], wheels),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        assert f"{log}: a wheel log" in err and f"odos replay {log} --out" in err, err
        assert not (tmp_path / "p.png").exists()


def test_each_stopped_process_is_judged_on_its_own():
    """An outside reviewer's: a fleet's processes share the name "localisation", so one killed
    before the stop hid another that hung and was SIGKILLed at the stop ("stopped (clean)").
    Real processes with those ends: the hung one is an error, the killed ones are said only."""
    from odos.cli.up import stop_report

    def ended_by(sig):
        proc = subprocess.Popen([sys.executable, "-c", f"import os; os.kill(os.getpid(), {sig})"])
        proc.wait(30)
        return proc

    killed_before, hung, killed_during = (ended_by(signal.SIGKILL) for _ in range(3))
    before = [("localisation", killed_before)]
    after = [*before, ("localisation", hung), ("tf_tree", killed_during)]
    lines, errors = stop_report(before, after, forced=[hung])
    assert lines == [
        "localisation was killed (code -9) before the stop",
        "localisation ended with code -9 while stopping",
        "tf_tree was killed (code -9) as the stack stopped",
    ]
    assert errors == 1


def test_an_empty_ns_is_refused_not_the_default(capsys):
    """`--ns "$ROBOT"` with ROBOT unset moved the default robot (puzzlebot)."""
    assert main(["set-pose", "1", "2", "0", "--ns", "", "-e", "tcp/127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("odos set-pose: error: ns: expected `str` matching regex"), err
    assert "''" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "endpoint,said",
    [
        ("tcp/127.0.0.1:99999", "'tcp/127.0.0.1:99999': '99999' is not a port (1-65535)"),
        (
            "tcp/127.0.0.1",
            "'tcp/127.0.0.1' has no port; write tcp/HOST:PORT, e.g. tcp/127.0.0.1:7447",
        ),
        ("tcp/localhost:18447x", "'tcp/localhost:18447x': '18447x' is not a port (1-65535)"),
        ("tls/:7447", "'tls/:7447' has no host; write tls/HOST:PORT, e.g. tls/127.0.0.1:7447"),
        ("tcp/127.0.0.1:0", "'tcp/127.0.0.1:0': '0' is not a port (1-65535)"),
        # a reviewer's: still taken after the first fix
        (
            "tcp/127.0.0.1:7447,tcp/127.0.0.1:7448",
            "'tcp/127.0.0.1:7447,tcp/127.0.0.1:7448' is several endpoints in one; give each "
            "on its own (-e A -e B, or a list)",
        ),
        ("tcp/::1:7447", "'tcp/::1:7447': an IPv6 address goes in brackets (tcp/[::1]:7447)"),
        ("tcp/127.0.0.1:7447:7447", "'tcp/127.0.0.1:7447:7447': a host has one port"),
    ],
)
def test_an_endpoint_that_can_never_work_is_one_line_before_anything_starts(endpoint, said, capsys):
    """Zenoh took them and retried forever: a service "waiting for the router", a tool
    "cannot reach the Zenoh router ... start one", a robot's router cut off from the unit
    (router.connect), each in a program that looked healthy (an outside tester's)."""
    assert main(["nodes", "-e", endpoint]) == 2
    assert capsys.readouterr().err.strip() == f"odos nodes: error: zenoh.connect (-e): {said}"
    if "," in endpoint:
        return  # a --router.connect or -p value is a comma-separated list: two good endpoints
    with pytest.raises(SystemExit) as stop:
        main(["router", "-l", "tcp/127.0.0.1:7447", "--router.connect", endpoint])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip() == f"odos router: error: router.connect: {said}"
    assert main(["up", "-p", f"router.connect={endpoint}", "--log-dir", "/nonexistent/x"]) == 2
    assert capsys.readouterr().err.strip() == f"odos up: error: router.connect: {said}"


def test_a_router_listening_on_port_0_is_a_free_port_but_never_joins_itself(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["router", "-l", "tcp/127.0.0.1:0", "--router.connect", "tcp/127.0.0.1:0"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "odos router: error: router.connect: 'tcp/127.0.0.1:0': '0' is not a port (1-65535)"
    )
    port = free_port()
    for own in (f"tcp/127.0.0.1:{port}", f"tcp/localhost:{port}"):  # one listener, two names
        with pytest.raises(SystemExit) as stop:
            main(["router", "-l", f"tcp/127.0.0.1:{port}", "-e", own])
        assert stop.value.code == 2
        assert capsys.readouterr().err.strip() == (
            f"odos router: error: router.connect: '{own}' is this router's own "
            f"listen endpoint; it joins other routers (the unit's: tcp/ecu.local:7447)"
        )
    assert main(["up", "-l", "tcp/127.0.0.1:0", "--log-dir", "/nonexistent/x"]) == 2
    assert capsys.readouterr().err.strip() == (
        "odos up: error: zenoh.listen (-l): 'tcp/127.0.0.1:0': '0' is not a port (1-65535)"
    )


def test_a_port_in_use_is_one_line_without_zenohs_source_paths(capsys):
    import socket

    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        with pytest.raises(SystemExit) as stop:
            main(["router", "-l", f"tcp/127.0.0.1:{port}"])
    assert stop.value.code == 1
    assert capsys.readouterr().err.strip() == (
        f"odos router: error: cannot listen on tcp/127.0.0.1:{port}: the port is in use "
        f"(another router?); choose another with -l"
    )


def test_playing_a_bag_of_no_type_odos_plays_says_so(tmp_path, capsys):
    """A bag of std_msgs/String only "played 0 messages", exit 0 (an outside tester's): it is
    one line naming the topic and its type, before any session opens."""
    from odos.bag import BagWriter

    chatter = tmp_path / "chatter"
    bag = BagWriter(chatter)
    bag.write("chatter", "std_msgs/msg/String", 1, {"data": "hello"})
    bag.close()
    assert main(["play", str(chatter), "-e", "tcp/127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        f"odos play: error: {chatter}: no topic of a type odos plays: chatter "
        f"(std_msgs/msg/String); it plays "
    ), err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "pose,said", [(("nan", "0", "0"), "x nan"), (("0", "0", "inf"), "yaw inf")]
)
def test_set_pose_of_no_number_says_so_in_its_words(pose, said, capsys):
    """`set-pose nan 0 0` answered "Expected `float` >= -1.79e308" (an outside tester's)."""
    assert main(["set-pose", *pose, "-e", "tcp/127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"odos set-pose: error: {said}: not a number a pose can hold", err

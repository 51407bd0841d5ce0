"""Identity, not pid (issue 19, point 1): every service instance is known by its Zenoh session
id, so restart detection, `odos nodes`, `odos probe` and `odos up` work when every process is
pid 1 (each service in its own PID namespace, as under compose); a second instance of a
service in a namespace is refused in one line; liveliness tokens odos did not make are ignored
and counted, never trusted, never a traceback."""

from __future__ import annotations

import math
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest
from conftest import (
    ROOT,
    SIM_RATE_HZ,
    Recorder,
    client,
    node_info,
    odos_cli,
    start_router,
    wait_for,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(240)]


def _pidns_reason() -> str:
    if shutil.which("unshare") is None:
        return "unshare (util-linux) is not installed"
    probe = subprocess.run(
        ["unshare", "--pid", "--fork", "--kill-child", "--mount-proc", "true"],
        capture_output=True,
        text=True,
    )
    if probe.returncode != 0:
        return f"cannot make a PID namespace here (needs root): {probe.stderr.strip()[:100]}"
    return ""


def in_pid_namespace(service: str, endpoint: str, log) -> subprocess.Popen:
    """``python -m services.<service>`` as pid 1 of its own PID namespace; killing the returned
    unshare process kills it (--kill-child)."""
    return subprocess.Popen(
        [
            "unshare",
            "--pid",
            "--fork",
            "--kill-child",
            "--mount-proc",
            sys.executable,
            "-m",
            f"services.{service}",
            "-e",
            endpoint,
        ],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
    )


def stamp_s(sample) -> float:
    stamp = sample[1]["header"]["stamp"]
    return stamp["sec"] + stamp["nanosec"] * 1e-9


def pose(sample) -> tuple[float, float, float]:
    p = sample[1]["pose"]
    p = p.get("pose", p)
    q = p["orientation"]
    return p["position"]["x"], p["position"]["y"], 2 * math.atan2(q["z"], q["w"])


def test_every_service_as_pid_1_is_told_apart_and_a_restarted_bridge_is_not_motion(
    processes, tmp_path
):
    reason = _pidns_reason()
    if reason:
        pytest.skip(reason)
    endpoint = start_router(processes)
    logs = {}
    procs = {}
    try:
        for name in ("encoder_bridge", "localisation", "tf_tree", "joint_states"):
            logs[name] = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 (closed below)
            procs[name] = in_pid_namespace(name, endpoint, logs[name])
        with client(endpoint) as session:
            processes.wait_alive(
                session, "puzzlebot", ["encoder_bridge", "localisation", "tf_tree", "joint_states"]
            )
            nodes = odos_cli("nodes", "-e", endpoint)
            assert nodes.returncode == 0, nodes.stderr
            rows = [line.split() for line in nodes.stdout.splitlines()[1:] if line.strip()]
            services = {r[1]: r for r in rows}
            assert set(services) == {
                "router",
                "encoder_bridge",
                "localisation",
                "tf_tree",
                "joint_states",
            }, nodes.stdout
            pid_of = {r[1]: r[4] for r in rows}
            assert all(pid_of[s] == "1" for s in services if s != "router"), nodes.stdout
            assert len({r[2] for r in rows}) == 5  # five instances, told apart
            probe = odos_cli("probe", "localisation", "-e", endpoint)
            assert probe.returncode == 0 and "pid 1)" in probe.stdout, probe.stdout

            rec = Recorder(session, "puzzlebot/**")
            rec.wait("puzzlebot/odom", 150)
            killed_at = time.time()  # every sample of the old bridge is stamped before it
            procs["encoder_bridge"].send_signal(signal.SIGKILL)  # pid 1 of its namespace
            procs["encoder_bridge"].wait(10)
            procs["encoder_bridge"] = in_pid_namespace(
                "encoder_bridge", endpoint, logs["encoder_bridge"]
            )

            # the new bridge is pid 1 again, with counters from 0: a new instance, a new reference
            # (told from the old one by the stamps: a loaded localisation still publishes the
            # old bridge's last odom after the kill)
            def new(s) -> bool:
                return stamp_s(s) > killed_at

            truths = wait_for(
                lambda: (
                    [s for s in rec.get("puzzlebot/ground_truth") if new(s)][:200]
                    if sum(new(s) for s in rec.get("puzzlebot/ground_truth")) >= 200
                    else None
                ),
                60,
                "200 ground truth samples of the new bridge",
            )
            wait_for(lambda: any(new(s) for s in rec.get("puzzlebot/odom")), 30, "its odom")
            odom = rec.get("puzzlebot/odom")
            before = [s for s in odom if not new(s)][-1]  # in order: the old bridge's last
            by_stamp = {str(s[1]["header"]["stamp"]): s for s in truths}
            after = [s for s in odom if new(s) and str(s[1]["header"]["stamp"]) in by_stamp]
            assert after, "no odom from the new bridge's samples"
            x0, y0, th0 = pose(before)
            worst = 0.0
            for s in after:  # the kept pose, moved by what the new simulator truly drove
                gx, gy, _ = pose(by_stamp[str(s[1]["header"]["stamp"])])
                ex = x0 + math.cos(th0) * gx - math.sin(th0) * gy
                ey = y0 + math.sin(th0) * gx + math.cos(th0) * gy
                x, y, _ = pose(s)
                worst = max(worst, math.hypot(x - ex, y - ey))
            assert worst < 0.05, f"the restarted bridge moved the pose by {worst:.3f} m"
            rec.close()
            counters = node_info(session, "puzzlebot", "localisation")["counters"]
            assert counters.get("source restarts", 0) >= 1, counters

            # a second localisation in the namespace: refused in one line, nothing published
            with open(tmp_path / "second.log", "wb") as log:
                second = in_pid_namespace("localisation", endpoint, log)
                assert second.wait(120) == 2
            out = (tmp_path / "second.log").read_text()
            assert "Traceback" not in out
            refusal = [line for line in out.splitlines() if "refusing" in line]
            assert len(refusal) == 1 and "already serves ns puzzlebot" in refusal[0], out
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                p.wait(10)
        for log in logs.values():
            log.close()


def test_tokens_odos_did_not_make_are_ignored_counted_and_never_a_traceback(pipeline, tmp_path):
    endpoint, session, _ = pipeline
    rec = Recorder(session, "puzzlebot/**")
    stop = threading.Event()
    declared = [0]

    def flood():  # anonymous encoder_bridge tokens coming and going, fast
        with client(endpoint) as stranger:
            k = 0
            while not stop.is_set():
                k += 1
                token = stranger.liveliness().declare_token(
                    f"odos/alive/puzzlebot/encoder_bridge/{100000 + k}"
                )
                token.undeclare()
                declared[0] = k

    try:
        rec.wait("puzzlebot/odom", 100)
        with client(endpoint) as stranger:
            odd = [
                stranger.liveliness().declare_token(key)
                for key in (
                    "odos/alive/puzzlebot/encoder_bridge/notanumber",
                    "odos/alive/puzzlebot/localisation/4242",
                    "odos/alive/other/encoder_bridge/not-a-number",
                    # the right shape, from a session that does not answer info
                    "odos/alive/puzzlebot/encoder_bridge/deadbeefdeadbeef",
                )
            ]
            thread = threading.Thread(target=flood, daemon=True)
            thread.start()
            n = len(rec.get("puzzlebot/odom"))
            rec.wait("puzzlebot/odom", n + round(3 * SIM_RATE_HZ), timeout=60)  # 3 s of flood
            wait_for(lambda: declared[0] > 200, 60, "the flood did not run")
            stop.set()
            thread.join(10)
            # the pose still follows the truth: not frozen by the tokens
            truth = {str(s[1]["header"]["stamp"]): s for s in rec.get("puzzlebot/ground_truth")}
            recent = [
                s for s in rec.get("puzzlebot/odom")[-100:] if str(s[1]["header"]["stamp"]) in truth
            ]
            assert recent
            errors = [
                math.dist(pose(s)[:2], pose(truth[str(s[1]["header"]["stamp"])])[:2])
                for s in recent
            ]
            assert max(errors) < 0.03, max(errors)
            # and it moves with it (driving or turning on the spot at a corner): not frozen
            (x0, y0, t0), (x1, y1, t1) = pose(recent[0]), pose(recent[-1])
            assert (
                math.hypot(x1 - x0, y1 - y0) > 0.02 or abs(math.remainder(t1 - t0, math.tau)) > 0.05
            )

            nodes = odos_cli("nodes", "-e", endpoint)
            assert nodes.returncode == 0 and "Traceback" not in nodes.stderr, nodes.stderr
            assert "4242" not in nodes.stdout and "notanumber" not in nodes.stdout
            assert "tokens odos did not make ignored" in nodes.stdout
            deadbeef = [line for line in nodes.stdout.splitlines() if "deadbeefdead" in line]
            assert len(deadbeef) == 1 and "no info reply" in deadbeef[0]
            probe = odos_cli("probe", "encoder_bridge", "-e", endpoint)
            assert probe.returncode == 0 and "Traceback" not in probe.stderr, probe.stderr
            none = odos_cli("probe", "localisation", "-e", endpoint, "--ns", "other")
            assert none.returncode == 1 and "Traceback" not in none.stderr
            # odos up joining this router for another robot: the odd tokens do not stop it
            up = odos_cli(
                "up",
                "--no-router",
                "-e",
                endpoint,
                "--ns",
                "other",
                "--duration",
                "2",
                "--log-dir",
                str(tmp_path / "up"),
                "--startup-timeout",
                "120",
                timeout=200,
            )
            assert "Traceback" not in up.stderr, up.stderr
            assert up.returncode == 0 and "odos up: router at" in up.stdout, up.stderr
            for token in odd:
                token.undeclare()
    finally:
        stop.set()
        rec.close()

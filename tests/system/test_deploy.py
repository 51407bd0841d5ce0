"""Deployment (issue 5): the compose files checked by the real Compose parser and run as local
processes, two robots in one router, and two hosts joined by a veth pair."""

import fnmatch
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from conftest import ROOT, SIM_RATE_HZ, Recorder, cli_env, client, free_port

from odos.config import load_config
from odos.runtime import ServiceGroup, process_health_path

pytestmark = [pytest.mark.timeout(120)]


def compose_binary() -> Path:
    """The Docker Compose binary that the compose-go package ships (its Python wrapper drops the
    exit status, so the binary is called directly)."""
    import compose

    return Path(compose.__file__).parent / "docker-compose"


def compose(*args, env=None):
    return subprocess.run(
        [str(compose_binary()), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **(env or {})},
    )


#: every compose file (with the overlays), as a user starts it
COMPOSE_FILES = [
    (["docker-compose.yml"], {}),
    (["docker-compose.yml", "docker-compose.two-robots.yml"], {}),
    (["docker-compose.ecu.yml"], {"ODOS_ROBOT_ADDRESS": "127.0.0.1"}),
    (["docker-compose.yml", "docker-compose.ros2-robot.yml"], {}),
    (["docker-compose.yml", "docker-compose.secure.yml"], {}),
    (
        ["docker-compose.fleet.yml", "--profile", "unit", "--profile", "robot"],
        {"ODOS_UNIT_ADDRESS": "127.0.0.1"},
    ),
]


def test_every_compose_file_is_listed():
    listed = {f for files, _ in COMPOSE_FILES for f in files}
    assert {p.name for p in ROOT.glob("docker-compose*.yml")} <= listed


@pytest.mark.parametrize("files,env", COMPOSE_FILES)
def test_compose_files_are_valid_for_the_real_parser(files, env):
    args = compose_args(files)
    proc = compose(*args, "config", "--quiet", env=env)
    assert proc.returncode == 0, proc.stderr


def test_the_parser_catches_a_broken_file(tmp_path):
    broken = tmp_path / "docker-compose.yml"
    broken.write_text(
        (ROOT / "docker-compose.yml").read_text().replace("    command:", "    comand:", 1)
    )  # a typo the schema refuses
    (tmp_path / "deploy").mkdir()
    proc = subprocess.run(
        [str(compose_binary()), "-f", str(broken), "config", "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode != 0 and "comand" in proc.stderr
    proc = compose(
        "-f", "docker-compose.ecu.yml", "config", "--quiet", env={"ODOS_ROBOT_ADDRESS": ""}
    )
    assert proc.returncode != 0 and "ODOS_ROBOT_ADDRESS" in proc.stderr


def compose_args(files) -> list[str]:
    """-f before each file; a --profile NAME pair passed as given."""
    out, it = [], iter(files)
    for f in it:
        out += [f, next(it)] if f == "--profile" else ["-f", f]
    return out


def compose_config(*files, env=None) -> dict:
    args = compose_args(files)
    proc = compose(*args, "config", "--format", "json", env=env)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.parametrize("files,env", COMPOSE_FILES)
def test_every_healthcheck_reads_the_file_its_process_really_writes(files, env):
    """The file a healthcheck stats matches the one the service's process keeps: the path the
    real config loader gives that process from the service's own environment and the params
    file compose mounts (deploy/), named as Node.health_path names it."""
    cfg = compose_config(*files, env=env)
    checked = 0
    for name, svc in cfg["services"].items():
        if "healthcheck" not in svc or svc["healthcheck"].get("disable"):
            continue
        command = svc["command"]
        if "-m" not in command or not command[command.index("-m") + 1].startswith("services."):
            continue  # not an odos process (a ROS bridge has its own check)
        process = command[command.index("-m") + 1].removeprefix("services.")
        environment = {
            k: v.replace("/etc/odos", str(ROOT / "deploy"))
            for k, v in (svc.get("environment") or {}).items()
            if v is not None and not k.endswith(("ADDRESS", "CONNECT", "LISTEN"))
        }
        settings = load_config(env=environment).settings
        written = process_health_path(settings, process)
        test = " ".join(svc["healthcheck"]["test"][1:])
        patterns = re.findall(r"/tmp/odos\.health[^\s)\"']*", test)
        assert written and patterns, (name, written, test)
        assert all(fnmatch.fnmatchcase(written, p) for p in patterns), (name, written, patterns)
        checked += 1
    assert checked


def test_every_service_has_restart_healthcheck_and_waits_for_a_healthy_router():
    cfg = compose_config("docker-compose.yml")
    services = cfg["services"]
    assert set(services) == {"router", "encoder_bridge", "localisation", "tf_tree", "joint_states"}
    for name, svc in services.items():
        assert svc["restart"] == "unless-stopped"
        assert svc["healthcheck"]["test"][0] == "CMD-SHELL"
        assert "/tmp/odos.health" in svc["healthcheck"]["test"][1]
        assert svc["environment"]["ODOS_HEALTH_FILE"] == "/tmp/odos.health"
        if name != "router":
            assert svc["depends_on"]["router"]["condition"] == "service_healthy"
            assert svc["environment"]["ODOS_CONNECT"] == "tcp/router:7447"
    import zenoh

    router_cfg = zenoh.Config.from_file(str(ROOT / "deploy" / "router.json5"))
    assert json.loads(router_cfg.get_json("scouting/multicast/enabled")) is False
    from odos.config import load_config

    s = load_config(str(ROOT / "deploy" / "odos.toml"), env={}).settings
    assert s.zenoh.multicast_scouting is False


def test_the_ros2_robot_overlay_runs_odos_in_the_bridge_format_with_a_matching_bridge():
    import json5

    cfg = compose_config("docker-compose.yml", "docker-compose.ros2-robot.yml")
    services = cfg["services"]
    assert {"micro_ros_agent", "zenoh_bridge_ros2dds"} <= set(services)
    for name in ("encoder_bridge", "localisation", "tf_tree", "joint_states"):
        assert services[name]["environment"]["ODOS_ROS2_FORMAT"] == "bridge", name
    bridge = json5.loads((ROOT / "deploy" / "zenoh-bridge-ros2dds.json5").read_text())
    ros2dds = bridge["plugins"]["ros2dds"]
    from odos.config import load_config
    from odos.ros2 import bridge_key, ros2_topics

    s = load_config(str(ROOT / "deploy" / "odos.toml"), env={"ODOS_ROS2_FORMAT": "bridge"}).settings
    assert ros2dds["namespace"].strip("/") == s.ros2.bridge_namespace
    topics = ros2_topics(s.ros2, s.ns)
    assert {topics.right_wheel.name, topics.left_wheel.name} <= set(ros2dds["allow"]["publishers"])
    assert {
        t.name
        for t in (topics.cmd_vel, topics.odom, topics.tf, topics.tf_static, topics.joint_states)
    } <= set(ros2dds["allow"]["subscribers"])
    assert bridge_key(s.ros2.bridge_namespace, topics.odom.name) == "odom"
    assert bridge["timestamping"]["enabled"]["client"] is True
    ecu = compose_config("docker-compose.ecu.yml", env={"ODOS_ROBOT_ADDRESS": "127.0.0.1"})
    assert ecu["services"]["localisation"]["environment"]["ODOS_ROS2_FORMAT"] == "rmw_zenoh"


def test_the_secure_overlay_runs_every_service_with_its_own_identity_over_tls():
    cfg = compose_config("docker-compose.yml", "docker-compose.secure.yml")
    for name, svc in cfg["services"].items():
        cmd = svc["command"]
        assert cmd[cmd.index("--secure") + 1] == "/etc/odos/secure", name
        if name != "router":
            assert svc["environment"]["ODOS_CONNECT"] == "tls/router:7447", name
    assert "tls/0.0.0.0:7447" in cfg["services"]["router"]["command"]


@pytest.mark.zenoh
def test_the_secure_overlay_runs_as_compose_starts_it_from_a_folder_made_elsewhere(
    processes, tmp_path
):
    """`odos certs` as the README says (the CA kept in another folder), the folder then copied
    to another path (ODOS_SECURE_DIR), and every service started with compose's own command,
    environment and mount points: they connect over TLS, and the keys are the image user's
    alone."""
    from odos.security import make_certs

    ca, made = tmp_path / "ca", tmp_path / "made"
    make_certs(ca)
    make_certs(made, ["router"], ca_dir=ca)
    assert not (made / "ca.key").exists()  # the CA's key stayed where it is kept
    elsewhere = tmp_path / "srv" / "odos-secure"
    shutil.copytree(made, elsewhere)
    shutil.rmtree(made)  # no path of the folder it was made in survives
    cfg = compose_config(
        "docker-compose.yml", "docker-compose.secure.yml", env={"ODOS_SECURE_DIR": str(elsewhere)}
    )
    uid = re.search(r"useradd .*--uid (\d+)", (ROOT / "Dockerfile").read_text()).group(1)
    for name, svc in cfg["services"].items():
        assert svc["user"] == f"{uid}:{uid}", name  # the image's user reads the keys
        assert {"source": str(elsewhere), "target": "/etc/odos/secure"}.items() <= next(
            v for v in svc["volumes"] if v["target"] == "/etc/odos/secure"
        ).items()
    for key in elsewhere.rglob("*.key"):
        assert key.stat().st_mode & 0o777 == 0o600, key  # readable by their owner only
    port = free_port()
    started = run_compose_locally(cfg, processes, tmp_path, port)
    from odos.config import ZenohParameters
    from odos.runtime import open_session

    monitor = open_session(
        ZenohParameters(config=str(elsewhere / "monitor.json5"), connect=[f"tls/127.0.0.1:{port}"]),
        mode="client",
        listen=[],
    )
    try:
        processes.wait_alive(monitor, "puzzlebot", [n for n in started if n != "router"])
        rec = Recorder(monitor, "puzzlebot/**")
        rec.wait("puzzlebot/odom", 20)
        rec.wait("puzzlebot/joint_states", 20)
        rec.close()
    finally:
        monitor.close()


def test_the_deployment_toml_holds_every_parameter():
    import tomllib

    from odos.config import all_keys

    doc = tomllib.loads((ROOT / "deploy" / "odos.toml").read_text())
    present = {k for k in doc if not isinstance(doc[k], dict)}
    present |= {f"{s}.{k}" for s, table in doc.items() if isinstance(table, dict) for k in table}
    assert present == set(all_keys())


def localise(text: str, port: int) -> str:
    """The router's host name (and the all-interfaces address) mapped to 127.0.0.1."""
    return (
        text.replace("router:7447", f"127.0.0.1:{port}")
        .replace("0.0.0.0:7447", f"127.0.0.1:{port}")
        .replace(":7447", f":{port}")
    )


def run_compose_locally(cfg: dict, procs: ServiceGroup, tmp: Path, port: int) -> dict:
    """Start each compose service's command with its environment as a local process; bind
    mounts become a localised copy of their source folder."""
    mounts = {}
    started = {}
    order = sorted(cfg["services"], key=lambda n: n != "router")
    for name in order:
        svc = cfg["services"][name]
        for vol in svc.get("volumes", []):
            src = Path(vol["source"])
            if src not in mounts:
                copy = tmp / f"mount{len(mounts)}"
                shutil.copytree(src, copy)  # modes kept (a key stays 0600)
                for f in copy.rglob("*"):
                    if f.suffix in (".json5", ".toml"):
                        f.write_text(localise(f.read_text(), port))
                mounts[src] = copy

        def subst(text, name=name, svc=svc):
            # the deepest mount first: /etc/odos/secure inside /etc/odos
            for vol in sorted(svc.get("volumes", []), key=lambda mount: -len(mount["target"])):
                text = text.replace(vol["target"], str(mounts[Path(vol["source"])]))
            # every container has its own /tmp; here they share one
            text = text.replace("/tmp/odos.health", str(tmp / f"{name}.health"))
            return localise(text, port)

        cmd = [subst(c) for c in svc["command"]]
        assert cmd[:2] == ["python", "-m"]
        env = {k: subst(v) for k, v in (svc.get("environment") or {}).items()}
        started[name] = (procs.start(name, cmd[1:], env=env), svc, subst)
        if name == "router":
            procs.wait_for_port(f"tcp/127.0.0.1:{port}", started[name][0])
    return started


@pytest.mark.zenoh
def test_compose_services_run_as_local_processes_and_data_flows(processes, tmp_path):
    port = free_port()
    cfg = compose_config("docker-compose.yml")
    started = run_compose_locally(cfg, processes, tmp_path, port)
    session = client(f"tcp/127.0.0.1:{port}")
    try:
        processes.wait_alive(session, "puzzlebot", [n for n in started if n != "router"])
        rec = Recorder(session, "puzzlebot/**")
        rec.wait("puzzlebot/odom", 50)
        rec.wait("puzzlebot/tf", 50)
        rec.wait("puzzlebot/joint_states", 50)
        rec.close()
        # each healthcheck, run as compose runs a CMD-SHELL test
        for name, (_, svc, subst) in started.items():
            assert healthy(svc, subst), name
        # a frozen service is noticed: its health file stops being rewritten
        proc, svc, subst = started["localisation"]
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            assert wait_until(lambda: not healthy(svc, subst), 15), "frozen, still healthy"
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        assert wait_until(lambda: healthy(svc, subst), 15), "thawed, not healthy again"
    finally:
        session.close()


def healthy(svc: dict, subst) -> bool:
    # `$$` is compose's escape for a `$` the container's shell sees
    kind, test = svc["healthcheck"]["test"][0], subst(svc["healthcheck"]["test"][1])
    test = test.replace("$$", "$")
    assert kind == "CMD-SHELL"
    return subprocess.run(["sh", "-c", test], capture_output=True, timeout=10).returncode == 0


def wait_until(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.2)
    return False


@pytest.mark.zenoh
def test_two_robots_keep_separate_correct_odometry(processes, tmp_path):
    port = free_port()
    cfg = compose_config("docker-compose.yml", "docker-compose.two-robots.yml")
    started = run_compose_locally(cfg, processes, tmp_path, port)
    assert len(started) == 9
    session = client(f"tcp/127.0.0.1:{port}")
    try:
        for ns in ("robot1", "robot2"):
            processes.wait_alive(
                session, ns, ["encoder_bridge", "localisation", "tf_tree", "joint_states"]
            )
        rec = Recorder(session, "*/**")
        # the first 3 s: robot1 is still on its first (straight) side of 1 m at 0.2 m/s
        rec.wait("robot1/odom", round(3 * SIM_RATE_HZ))
        rec.wait("robot2/odom", round(3 * SIM_RATE_HZ))
        rec.close()
        ends = {}
        for ns in ("robot1", "robot2"):
            odom = rec.get(f"{ns}/odom")
            truth = {str(r["header"]["stamp"]): r for _, r, _ in rec.get(f"{ns}/ground_truth")}
            assert odom[-1][1]["header"]["frame_id"] == f"{ns}/odom"
            assert odom[-1][1]["child_frame_id"] == f"{ns}/base_footprint"
            matched = 0
            for _, raw, _ in odom:
                gt = truth.get(str(raw["header"]["stamp"]))
                if gt:
                    p, g = raw["pose"]["pose"]["position"], gt["pose"]["position"]
                    assert abs(p["x"] - g["x"]) < 0.02 and abs(p["y"] - g["y"]) < 0.02
                    matched += 1
            assert matched > 2 * SIM_RATE_HZ  # of the 3 s
            ends[ns] = odom[-1][1]["pose"]["pose"]
            tfs = [t for _, m, _ in rec.get(f"{ns}/tf") for t in m["transforms"]]
            assert {t["child_frame_id"] for t in tfs} == {
                f"{ns}/base_footprint",
                f"{ns}/wheel_right_link",
                f"{ns}/wheel_left_link",
            }
        # robot1 drives its square (straight first), robot2 a circle (turning from the start)
        assert abs(ends["robot1"]["orientation"]["z"]) < 1e-9
        assert abs(ends["robot2"]["orientation"]["z"]) > 0.05
        statics = list(session.get("robot2/tf_static", timeout=3))
        import msgspec

        m = msgspec.msgpack.decode(statics[0].ok.payload.to_bytes())
        m2o = [t for t in m["transforms"] if t["child_frame_id"] == "robot2/odom"][0]
        assert m2o["header"]["frame_id"] == "map" and m2o["transform"]["translation"]["x"] == 2.0
    finally:
        session.close()


def _netns_available() -> str:
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    name = f"odos_probe_{uuid.uuid4().hex[:6]}"
    proc = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if proc.returncode != 0:
        return f"ip netns add failed: {proc.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return ""


def _ip(*args, check=True):
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr}")
    return proc.stdout


@pytest.fixture
def two_hosts():
    """Two network namespaces (robot and external unit) joined by a veth pair. The addresses
    exist only inside these two namespaces, which this test creates and deletes."""
    reason = _netns_available()
    if reason:
        print(f"skipping the two-host test: {reason}")
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:6]
    robot, unit = f"odos_robot_{tag}", f"odos_unit_{tag}"
    veth_r, veth_u = f"vr{tag}", f"vu{tag}"
    addr_r, addr_u = "10.203.47.1", "10.203.47.2"
    try:
        _ip("netns", "add", robot)
        _ip("netns", "add", unit)
        _ip("link", "add", veth_r, "type", "veth", "peer", "name", veth_u)
        _ip("link", "set", veth_r, "netns", robot)
        _ip("link", "set", veth_u, "netns", unit)
        for ns, dev, addr in ((robot, veth_r, addr_r), (unit, veth_u, addr_u)):
            _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield {"robot": robot, "unit": unit, "robot_addr": addr_r, "veth_unit": veth_u}
    finally:
        _ip("netns", "del", robot, check=False)
        _ip("netns", "del", unit, check=False)


def _rx_bytes(ns: str, dev: str) -> int:
    return int(
        _ip("-n", ns, "-j", "-s", "link", "show", dev)
        and json.loads(_ip("-n", ns, "-j", "-s", "link", "show", dev))[0]["stats64"]["rx"]["bytes"]
    )


@pytest.mark.zenoh
@pytest.mark.netns
def test_localisation_on_an_external_unit_over_a_veth_pair(two_hosts, processes):
    robot, unit, addr = two_hosts["robot"], two_hosts["unit"], two_hosts["robot_addr"]
    endpoint = f"tcp/{addr}:7447"

    def in_ns(ns, *args, name):
        return processes.start(
            name,
            [
                "-c",
                "import os,sys; os.execvp('ip', ['ip','netns','exec',"
                f"{ns!r},sys.executable,*sys.argv[1:]])",
                *args,
            ],
        )

    router = in_ns(
        robot,
        "-m",
        "services.router",
        "--config",
        str(ROOT / "deploy/router.json5"),
        "-l",
        endpoint,
        name="router",
    )
    # the router says when it listens (its port is inside the robot's namespace)
    deadline = time.monotonic() + 20
    while f"listening on {endpoint}" not in processes.log(router):
        assert router.poll() is None and time.monotonic() < deadline, processes.log(router)
        time.sleep(0.05)
    in_ns(robot, "-m", "services.encoder_bridge", "-e", endpoint, name="encoder_bridge")
    before = _rx_bytes(unit, two_hosts["veth_unit"])
    for name in ("localisation", "tf_tree", "joint_states"):
        in_ns(unit, "-m", f"services.{name}", "-e", endpoint, name=name)
    # a client on the external unit asks for the robot's pose through the router
    deadline = time.monotonic() + 60
    out = None
    while time.monotonic() < deadline:
        out = subprocess.run(
            [
                "ip",
                "netns",
                "exec",
                unit,
                sys.executable,
                "-m",
                "odos.cli",
                "tf",
                "echo",
                "map",
                "base_footprint",
                "--count",
                "1",
                "-e",
                endpoint,
            ],
            cwd=ROOT,
            env=cli_env(),
            capture_output=True,
            text=True,
            timeout=30,
        )
        if out.returncode == 0:
            break
        time.sleep(1)
    assert out is not None and out.returncode == 0, (out.stderr, processes.log(router))
    assert "- Translation:" in out.stdout
    wanted = {"router", "encoder_bridge", "localisation", "tf_tree", "joint_states"}
    deadline = time.monotonic() + 20
    while True:  # every service of both hosts, seen from the external unit
        nodes = subprocess.run(
            [
                "ip",
                "netns",
                "exec",
                unit,
                sys.executable,
                "-m",
                "odos.cli",
                "nodes",
                "-e",
                endpoint,
            ],
            cwd=ROOT,
            env=cli_env(),
            capture_output=True,
            text=True,
            timeout=30,
        )
        services = {line.split()[1] for line in nodes.stdout.splitlines()[1:] if line.split()}
        if wanted <= services or time.monotonic() > deadline:
            break
        time.sleep(1)
    assert wanted <= services, (nodes.stdout, nodes.stderr, processes.log(router))
    # the wheel samples really crossed the interface: hundreds of kilobytes in a few seconds
    assert _rx_bytes(unit, two_hosts["veth_unit"]) - before > 50_000

"""Issue 15 through real processes: the gyro reaches localisation from ROS 2 (a bridge's
sensor_msgs/Imu in CDR, from rosbags' own serialiser) and natively; bad IMU input is refused and
counted under its reason; when the IMU stops, the wheels go on alone, without a jump, and the
service says so."""

from __future__ import annotations

import math
import re
import time

import msgspec
import pytest
from conftest import (
    SERVICES,
    Recorder,
    client,
    node_info,
    replay_stack,
    service_group,
    start_router,
    wait_counters,
)
from rosbags.typesys import Stores, get_typestore

from odos.tf import yaw_from_quaternion

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]

STORE = get_typestore(Stores.ROS2_HUMBLE)
R, B = 0.05, 0.19


def ros_imu(t_ns: int, gz: float, frame: str = "imu_link") -> bytes:
    T = STORE.types
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
        frame_id=frame,
    )
    import numpy as np

    msg = T["sensor_msgs/msg/Imu"](
        header=header,
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.array([-1.0] + [0.0] * 8),
        angular_velocity=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=gz),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81),
        linear_acceleration_covariance=np.zeros(9),
    )
    return bytes(STORE.serialize_cdr(msg, "sensor_msgs/msg/Imu"))


def cdr_float(value: float) -> bytes:
    return bytes(
        STORE.serialize_cdr(STORE.types["std_msgs/msg/Float32"](data=value), "std_msgs/msg/Float32")
    )


def test_a_ros2_imu_through_the_bridge_is_fused(tmp_path):
    """/imu from the robot's side of a zenoh-bridge-ros2dds (CDR, its own stamps) arrives on
    puzzlebot/imu unchanged and localisation fuses it with the wheels: a gyro that agrees with
    the wheels leaves the analytic pose, and nothing is refused."""
    group = service_group(tmp_path)
    endpoint = start_router(group)
    for name in SERVICES:
        # the test's sends of a pair's two sides can be preempted apart (more than the 5 ms
        # default at load 10): they alternate, so 50 ms still pairs each right with its left
        group.start_service(
            name, "-e", endpoint, "-p", "ros2.format=bridge", "-p", "localisation.imu_fusion=gyro",
            "-p", "ros2.wheel_pair_window=0.05",
        )  # fmt: skip
    with group, client(endpoint) as bridge:
        group.wait_alive(bridge, "puzzlebot", SERVICES)
        native = Recorder(bridge, "puzzlebot/imu")
        odom = Recorder(bridge, "puzzlebot/odom")
        pubs = {k: bridge.declare_publisher(k) for k in ("VelocityEncR", "VelocityEncL", "imu")}
        deadline = time.monotonic() + 10
        while not all(p.matching_status.matching for p in pubs.values()):
            assert time.monotonic() < deadline, "the bridge's topics are not subscribed"
            time.sleep(0.02)
        t0 = time.time_ns()
        sent, rates = [], [(4.0, 4.0)] * 40 + [(2.0, -2.0)] * 60
        for k, (wr, wl) in enumerate(rates):
            # never two pairs at once after a stall of this sender (a loaded machine): their
            # stamps (taken as they pass the router: Float32 has none) would be closer than
            # localisation.min_dt, refused as any driver's burst is (52 of 100 once)
            time.sleep(max(0.002, (t0 + k * 10_000_000 - time.time_ns()) / 1e9))
            # the gyro stamps its sample when it takes it and sends it at once, as a driver
            # does; a bridge with timestamping stamps the wheel samples
            t = time.time_ns()
            pubs["imu"].put(ros_imu(t, R * (wr - wl) / B))
            pubs["VelocityEncR"].put(cdr_float(wr))
            pubs["VelocityEncL"].put(cdr_float(wl))
            sent.append(t)
        # the gyro samples on after the last wheel pair, as a robot's does: the last pairs,
        # stamped when they reached the bridge (later than the gyro's own stamps on a loaded
        # machine), wait for a gyro sample after them (53 of 60 odom once, the gyro stopped)
        while len(odom.get("puzzlebot/odom")) < 60 and len(sent) < len(rates) + 1500:
            time.sleep(0.01)
            sent.append(time.time_ns())
            pubs["imu"].put(ros_imu(sent[-1], R * 4.0 / B))
        got = native.wait("puzzlebot/imu", len(sent))
        first = got[0][1]
        assert first["header"]["frame_id"] == "imu_link"
        stamp = first["header"]["stamp"]
        assert stamp["sec"] * 10**9 + stamp["nanosec"] == sent[0]
        assert first["angular_velocity"]["z"] == pytest.approx(0.0)
        assert got[-1][1]["angular_velocity"]["z"] == pytest.approx(R * 4.0 / B, rel=1e-6)
        try:
            odom.wait("puzzlebot/odom", 60)
        except TimeoutError as exc:  # what became of the others: the counters say
            counters = node_info(bridge, "puzzlebot", "localisation")["counters"]
            raise AssertionError(f"{exc}; localisation's counters: {counters}") from None
        info = wait_counters(
            bridge,
            "puzzlebot",
            "localisation",
            lambda c: c.get("received puzzlebot/imu", 0) >= len(sent),
        )
        assert info["received puzzlebot/imu"] == len(sent)
        assert info.get("gyro fusion began", 0) >= 1, info
        assert not [k for k in info if k.startswith("rejected puzzlebot/imu")], info


def test_bad_imu_input_is_refused_and_a_lost_imu_leaves_the_wheels_without_a_jump(tmp_path):
    """The simulated robot drives its square with no IMU of its own; an outside client plays
    the gyro from the true motion, then lies (NaN, a wrong frame, a stamp out of order, a rate no
    robot turns at), then stops."""
    group = service_group(tmp_path)
    endpoint = start_router(group)
    for name in ("encoder_bridge", "localisation"):
        group.start_service(
            name,
            "-e",
            endpoint,
            "-p",
            "localisation.imu_fusion=gyro",
            "-p",
            "encoder_bridge.imu_rate_hz=0",
        )
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        odom = Recorder(peer, "puzzlebot/odom")
        last = {}

        def encode(t: float, gz, frame="imu_link") -> bytes:
            return msgspec.msgpack.encode(
                {
                    "header": {
                        "stamp": {"sec": int(t // 1), "nanosec": int(t % 1 * 1e9)},
                        "frame_id": frame,
                    },
                    "angular_velocity": {"x": 0.0, "y": 0.0, "z": gz},
                }
            )

        imu = peer.declare_publisher(
            "puzzlebot/imu", encoding="application/msgpack;sensor_msgs/msg/Imu"
        )

        def on_truth(sample) -> None:  # a gyro that tells the truth, stamped as the wheels
            msg = msgspec.msgpack.decode(sample.payload.to_bytes())
            t = msg["header"]["stamp"]["sec"] + msg["header"]["stamp"]["nanosec"] * 1e-9
            q = msg["pose"]["orientation"]
            yaw = float(yaw_from_quaternion(q["x"], q["y"], q["z"], q["w"]))
            if last and not last.get("stop"):
                rate = math.remainder(yaw - last["yaw"], 2 * math.pi) / (t - last["t"])
                imu.put(encode(t, rate))
                last["sent"] = last.get("sent", 0) + 1
            last.update(t=t, yaw=yaw)

        truth = peer.declare_subscriber("puzzlebot/ground_truth", on_truth)
        deadline = time.monotonic() + 20
        while last.get("sent", 0) < 300:  # 3 s fused
            assert time.monotonic() < deadline
            time.sleep(0.05)
        t_bad = last["t"] + 0.002
        for payload in (
            b"\xc1 not msgpack",
            encode(t_bad, float("nan")),
            encode(t_bad, 0.1, frame="base_link"),
            encode(t_bad - 0.5, 0.1),  # out of order (on the stream's clock)
            encode(t_bad + 5.0, 0.1),  # a gyro 5 s ahead: off the wheels' clock (issue 19)
            encode(t_bad + 0.001, 400.0),
        ):
            imu.put(payload)
        wait_counters(  # every lie has arrived and been refused
            peer,
            "puzzlebot",
            "localisation",
            lambda c: sum(v for k, v in c.items() if k.startswith("rejected puzzlebot/imu")) >= 6,
        )
        last["stop"] = True  # the gyro stops: the wheels go on alone (2 s of it, 200 poses)
        wait_counters(peer, "puzzlebot", "localisation", lambda c: "gyro lost: wheels alone" in c)
        odom.wait("puzzlebot/odom", len(odom.get("puzzlebot/odom")) + 200)
        truth.undeclare()
        info = node_info(peer, "puzzlebot", "localisation")["counters"]
        rejected = {k: v for k, v in info.items() if k.startswith("rejected puzzlebot/imu")}
        assert sum(rejected.values()) == 6, rejected  # each lie once, under its reason
        # not MessagePack, and NaN (a Finite field): both refused by the schema's decoder
        assert rejected["rejected puzzlebot/imu: sensor_msgs/msg/Imu"] == 2, rejected
        for reason in (
            "frame_id 'base_link' is not the IMU frame",
            "out-of-order stamp",
            "off the wheels' clock",
            "beyond max_gyro_rate",
            "angular_velocity.z",
        ):
            assert any(reason in k for k in rejected), (reason, rejected)
        assert info["gyro lost: wheels alone"] == 1, info
        # the odom's heading never jumps: at most a 10 ms step of the 0.5 rad/s turn
        poses = [
            yaw_from_quaternion(
                **{k: d["pose"]["pose"]["orientation"][k] for k in ("x", "y", "z", "w")}
            )
            for _, d, _ in odom.get("puzzlebot/odom")
        ]
        steps = [
            abs(math.remainder(float(b) - float(a), 2 * math.pi))
            for a, b in zip(poses, poses[1:], strict=False)
        ]
        assert len(steps) > 400 and max(steps) < 0.02, max(steps)


def test_replay_of_what_the_live_service_received_gives_its_very_poses(tmp_path):
    """One implementation: the wheels and the gyro the live localisation received (the simulated
    robot, slipping), replayed offline by odos's replay, give the poses it published, to the
    last bit."""
    import numpy as np

    from odos.odometry import LocalisationParameters, replay
    from odos.trajectory import ImuLog, WheelLog
    from schemas import Time

    group = service_group(tmp_path)
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        seen = Recorder(peer, "puzzlebot/**")  # before the services: nothing is missed
        params = (
            "-p",
            "localisation.imu_fusion=gyro",
            "-p",
            "encoder_bridge.slip_rate=0.5",
            "-p",
            "localisation.kr=1e-4",
            "-p",
            "localisation.kl=1e-4",
            # a wheel sample waits for its gyro up to 2 s of stamps (0.1 by default): a gyro
            # sample delivered 0.1 s after the wheels at load 10 let one step go on alone live
            # (5.8e-4 rad from the replay) where the log has it
            "-p",
            "localisation.imu_max_delay=2",
        )
        for name in ("encoder_bridge", "localisation"):
            group.start_service(name, "-e", endpoint, *params)
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        seen.wait("puzzlebot/odom", 400, timeout=30)
        wheels = seen.get("puzzlebot/wheels")
        gyro = seen.get("puzzlebot/imu")
        odom = seen.get("puzzlebot/odom")
        seen.close()

    def sec(header) -> float:
        return Time(**header["stamp"]).to_sec()

    t = np.array([sec(d["header"]) for _, d, _ in wheels])
    log = WheelLog(
        "ticks",
        t,
        np.array([d["right_ticks"] for _, d, _ in wheels]),
        np.array([d["left_ticks"] for _, d, _ in wheels]),
    )
    imu = ImuLog(
        np.array([sec(d["header"]) for _, d, _ in gyro]),
        np.array([d["angular_velocity"]["z"] for _, d, _ in gyro]),
    )
    offline = replay(
        log,
        LocalisationParameters(imu_fusion="gyro", kr=1e-4, kl=1e-4, imu_max_delay=2.0),
        imu=imu,
    )
    by_stamp = {
        round(float(s), 9): (x, y, th)
        for s, x, y, th in zip(offline.t, offline.x, offline.y, offline.theta, strict=False)
    }
    compared = 0
    for _, d, _ in odom[:-20]:  # the last few may still wait for their gyro offline too
        stamp = round(sec(d["header"]), 9)
        p = d["pose"]["pose"]
        yaw = float(yaw_from_quaternion(**p["orientation"]))
        x, y, th = by_stamp[stamp]
        assert (p["position"]["x"], p["position"]["y"]) == pytest.approx((x, y), abs=1e-12)
        assert math.remainder(yaw - th, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        compared += 1
    assert compared >= 380 and offline.counters["gyro slip rejected"] > 0


#: the standard definitions, for zenoh-ros2-sdk's own registry (it computes the type hash and
#: serialises from them: an independent implementation of the rmw_zenoh side)
MSG_FILES = {
    "sensor_msgs/msg/Imu": "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
    "float64[9] orientation_covariance\n"
    "geometry_msgs/Vector3 angular_velocity\n"
    "float64[9] angular_velocity_covariance\n"
    "geometry_msgs/Vector3 linear_acceleration\n"
    "float64[9] linear_acceleration_covariance\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "std_msgs/msg/Float32": "float32 data\n",
}


def test_an_rmw_zenoh_ros2_imu_publisher_is_fused(tmp_path, monkeypatch):
    """zenoh-ros2-sdk's ROS2Publisher (its own type hash, CDR and attachment) on /imu and on
    the wheel topics, as a robot running rmw_zenoh: localisation fuses the gyro."""
    import numpy as np
    import zenoh_ros2_sdk.message_registry as registry
    import zenoh_ros2_sdk.session as sdk_session
    from zenoh_ros2_sdk import ROS2Publisher

    for name, text in MSG_FILES.items():
        path = tmp_path / "msgs" / f"{name}.msg"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    monkeypatch.setattr(registry, "_registry", registry.MessageRegistry(str(tmp_path / "msgs")))
    monkeypatch.setenv(
        "ZENOH_CONFIG_OVERRIDE",
        'mode="client";listen/endpoints=[];scouting/multicast/enabled=false',
    )
    group = service_group(tmp_path / "logs")
    endpoint = start_router(group)
    port = int(endpoint.rsplit(":", 1)[1])
    for name in ("encoder_bridge", "localisation"):
        group.start_service(
            name,
            "-e",
            endpoint,
            "-p",
            "ros2.format=rmw_zenoh",
            "-p",
            "localisation.imu_fusion=gyro",
        )
    try:
        with group, client(endpoint) as peer:
            group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
            native = Recorder(peer, "puzzlebot/imu")
            odom = Recorder(peer, "puzzlebot/odom")
            imu = ROS2Publisher(
                topic="/imu",
                msg_type="sensor_msgs/msg/Imu",
                router_ip="127.0.0.1",
                router_port=port,
            )
            assert imu.type_hash == STORE.hash_rihs01("sensor_msgs/msg/Imu")
            wheels = [
                ROS2Publisher(
                    topic=t,
                    msg_type="std_msgs/msg/Float32",
                    router_ip="127.0.0.1",
                    router_port=port,
                )
                for t in ("/VelocityEncR", "/VelocityEncL")
            ]
            deadline = time.monotonic() + 10
            while not all(p.pub.matching_status.matching for p in (imu, *wheels)):
                assert time.monotonic() < deadline, "the ROS topics are not subscribed"
                time.sleep(0.02)
            T = imu.session_mgr.store.types
            turned, before = 0.0, None
            steps = [(4.0, 4.0)] * 30 + [(2.0, -2.0)] * 60
            for wr, wl in steps:
                wheels[0].publish(data=wr)
                wheels[1].publish(data=wl)
                now = time.time_ns()
                rate = R * (wr - wl) / B
                # over the time that really passed (the wheels carry their real send times: a
                # loaded machine's sleeps are longer than 10 ms)
                turned += rate * (now - before) / 1e9 if before is not None else 0.0
                before = now
                imu.publish(
                    header=T["std_msgs/msg/Header"](
                        stamp=T["builtin_interfaces/msg/Time"](
                            sec=now // 10**9, nanosec=now % 10**9
                        ),
                        frame_id="imu_link",
                    ),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.array([-1.0] + [0.0] * 8),
                    angular_velocity=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=rate),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81),
                    linear_acceleration_covariance=np.zeros(9),
                )
                time.sleep(0.01)
            got = native.wait("puzzlebot/imu", len(steps))
            assert got[-1][1]["angular_velocity"]["z"] == pytest.approx(R * 4.0 / B)
            assert got[-1][1]["header"]["frame_id"] == "imu_link"
            odom.wait("puzzlebot/odom", len(steps) - 15)
            info = wait_counters(
                peer,
                "puzzlebot",
                "localisation",
                lambda c: c.get("received puzzlebot/imu", 0) >= len(steps),
            )
            assert info.get("gyro fusion began", 0) >= 1, info
            assert not [k for k in info if k.startswith("rejected puzzlebot/imu")], info
            last = odom.get("puzzlebot/odom")[-1][1]["pose"]["pose"]["orientation"]
            # the gyro agrees with the wheels: the heading is the turn driven, up to the sleeps'
            # jitter in the wheels' stamps (their own clock: the SDK's attachment) and the last
            # samples still waiting for a gyro sample after theirs
            yaw = float(yaw_from_quaternion(**last))
            assert yaw == pytest.approx(turned, rel=0.15), (yaw, turned)
    finally:
        if sdk_session.ZenohSession._instance is not None:
            sdk_session.ZenohSession._instance.close()


@pytest.mark.parametrize("latency, fused", [(0.05, True), (0.3, False)])
def test_a_late_gyro_is_waited_for_up_to_imu_max_delay(tmp_path, latency, fused):
    """The simulated IMU's messages arrive `latency` s after their stamps: within
    localisation.imu_max_delay (0.1 s) the wheels wait and the gyro is fused; beyond it the
    wheels go on alone rather than hold the odometry back."""
    group = service_group(tmp_path)
    endpoint = start_router(group)
    for name in ("encoder_bridge", "localisation"):
        group.start_service(
            name,
            "-e",
            endpoint,
            "-p",
            "localisation.imu_fusion=gyro",
            "-p",
            f"encoder_bridge.imu_latency={latency}",
        )
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        odom = Recorder(peer, "puzzlebot/odom")
        odom.wait("puzzlebot/odom", 200, timeout=20)
        info = node_info(peer, "puzzlebot", "localisation")["counters"]
        assert info["received puzzlebot/imu"] > 100
        began, lost = info.get("gyro fusion began", 0), info.get("gyro lost: wheels alone", 0)
        if fused:
            assert began >= 1 and lost == 0, info
        else:
            # never held in fusion: a gyro this late covers a wheel sample only when the wheels'
            # own delivery fell behind (a stall, a loaded machine: seen in two full runs), and
            # then fusion is right for as long as it lasts; the wheels go on alone after it
            info = wait_counters(
                peer,
                "puzzlebot",
                "localisation",
                lambda c: c.get("gyro fusion began", 0) == c.get("gyro lost: wheels alone", 0),
                timeout=5,
            )


def test_encoder_bridge_replays_a_wheel_log_with_its_gyro_column(tmp_path):
    """source = replay: the wheels and the gz column of one CSV, at their recorded pace; the live
    localisation's last pose is the offline replay's."""
    import numpy as np

    from odos.odometry import LocalisationParameters, replay
    from odos.simulation import SimulationParameters, simulate_log
    from odos.trajectory import read_wheel_log

    log, imu, _, _ = simulate_log(3.0, SimulationParameters(slip_rate=1.0))
    csv = tmp_path / "run.csv"
    np.savetxt(
        csv,
        np.column_stack([log.t, log.right, log.left, np.interp(log.t, imu.t, imu.gz)]),
        fmt=["%.6f", "%d", "%d", "%.9f"],
        delimiter=",",
        header="t,ticks_r,ticks_l,gz",
        comments="",
    )
    group = service_group(tmp_path / "logs")
    endpoint = start_router(group)
    with group, client(endpoint) as peer:
        odom = Recorder(peer, "puzzlebot/odom")
        gyro = Recorder(peer, "puzzlebot/imu")
        # a wheel sample waits for its gyro up to imu_max_delay by stamps; offline every gyro
        # sample is in hand, live a loaded machine may deliver a tick's gyro after several
        # wheel samples (seen: 3e-5 m apart in `make test`), so here it may wait a whole second
        group.start_service(
            "localisation",
            "-e",
            endpoint,
            "-p",
            "localisation.imu_fusion=gyro",
            "-p",
            "localisation.imu_max_delay=1.0",
        )
        group.start_service(
            "encoder_bridge",
            "-e",
            endpoint,
            "-p",
            "localisation.imu_fusion=gyro",
            "-p",
            "encoder_bridge.source=replay",
            "-p",
            f"encoder_bridge.replay_file={csv}",
        )
        got = odom.wait("puzzlebot/odom", len(log.t) - 2, timeout=30)
        assert len(gyro.wait("puzzlebot/imu", len(log.t))) == len(log.t)
        info = wait_counters(
            peer,
            "puzzlebot",
            "localisation",
            lambda c: c.get("received puzzlebot/imu", 0) >= len(log.t),
        )
    offline = replay(read_wheel_log(csv), LocalisationParameters(imu_fusion="gyro"))
    assert offline.counters["gyro wheels alone"] <= 1  # the first interval
    last = got[-1][1]["pose"]["pose"]
    k = len(got) - 1  # the live odom's k-th pose is the offline one's (same references)
    assert last["position"]["x"] == pytest.approx(offline.x[k], abs=1e-6)
    assert last["position"]["y"] == pytest.approx(offline.y[k], abs=1e-6)
    assert float(yaw_from_quaternion(**last["orientation"])) == pytest.approx(
        offline.theta[k], abs=1e-6
    )
    assert info.get("gyro fusion began", 0) >= 1 and not any("rejected" in key for key in info), (
        info
    )


def _heading_errors_deg(odom: Recorder, truth: Recorder, n: int) -> list[float]:
    """The heading error (deg) of the last ``n`` odom poses against the truth at their stamps."""
    true = {
        str(d["header"]["stamp"]): d["pose"]["orientation"]
        for _, d, _ in truth.get("puzzlebot/ground_truth")
    }
    errors = []
    for _, d, _ in odom.get("puzzlebot/odom")[-n:]:
        q = true.get(str(d["header"]["stamp"]))
        if q is not None:
            est = float(yaw_from_quaternion(**d["pose"]["pose"]["orientation"]))
            errors.append(
                math.degrees(abs(math.remainder(est - float(yaw_from_quaternion(**q)), math.tau)))
            )
    assert errors, "no odom with a ground truth at its stamp"
    return errors


def _fused_pipeline(tmp_path, *sim: str):
    group = service_group(tmp_path)
    endpoint = start_router(group)
    for name in ("encoder_bridge", "localisation"):
        args = ["-e", endpoint, "-p", "localisation.imu_fusion=gyro"]
        for p in sim:
            args += ["-p", f"encoder_bridge.{p}"]
        group.start_service(name, *args)
    return group, endpoint


def _log_lines(group, service: str, text: str) -> list[str]:
    (proc,) = [p for n, p in group.procs if n == service]
    return [line for line in group.logs[proc.pid].read_text().splitlines() if text in line]


def test_a_gyro_bias_step_after_convergence_is_caught_and_the_heading_stays_true(tmp_path):
    """The simulated gyro's bias jumps by +0.3 rad/s 2.5 s into the drive (fused, converged:
    standing still and the first straight metre teach the bias). Localisation sees the wheels
    and the gyro disagree persistently, re-learns the bias, and the heading is back within a
    few degrees of the simulator's truth (the old main: 116 deg within 25 s). One log line per
    fusion change: fused once, one bias jump, never "wheels alone"."""
    group, endpoint = _fused_pipeline(tmp_path, "gyro_bias_step=0.3", "gyro_bias_step_time=2.5")
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        odom = Recorder(peer, "puzzlebot/odom")
        truth = Recorder(peer, "puzzlebot/ground_truth")
        wait_counters(peer, "puzzlebot", "localisation", lambda c: "gyro fusion began" in c)
        counters = wait_counters(
            peer, "puzzlebot", "localisation", lambda c: "gyro bias re-learnt" in c, timeout=30
        )
        odom.wait("puzzlebot/odom", len(odom.get("puzzlebot/odom")) + 150)  # 1.5 s after it
        # what the step turned the heading before it was caught stays (0.3 rad/s for the
        # detection's time): 1.3 deg on a quiet machine, 4.5-4.9 seen in `make test` at load 6;
        # the old main: 116 deg
        assert max(_heading_errors_deg(odom, truth, 50)) < 8.0
        assert counters["gyro fusion began"] == 1 and "gyro lost: wheels alone" not in counters
        assert len(_log_lines(group, "localisation", "gyro fused")) == 1
        assert len(_log_lines(group, "localisation", "its bias jumped by +0.")) == 1
        assert _log_lines(group, "localisation", "wheels alone") == []


def test_a_gyro_five_seconds_ahead_of_the_wheels_is_refused_and_the_wheels_lead(tmp_path):
    """The simulated gyro's clock runs 5 s ahead of the wheels' (gyro_clock_offset): every
    sample is refused as off the wheels' clock, with one line naming it (the limiter's: one per
    reason per 10 s), fusion never begins, and the heading is the wheels' (on the truth)."""
    # at the 100 Hz default: the wheels alone within 1 deg over the last 100 poses
    group, endpoint = _fused_pipeline(
        tmp_path, "gyro_clock_offset=5.0", "rate_hz=100", "imu_rate_hz=100"
    )
    with group, client(endpoint) as peer:
        group.wait_alive(peer, "puzzlebot", ("encoder_bridge", "localisation"))
        odom = Recorder(peer, "puzzlebot/odom")
        truth = Recorder(peer, "puzzlebot/ground_truth")
        imu = "rejected puzzlebot/imu"
        refused = f"{imu}: gyro stamp N s is N s off the wheels' clock (clock_tolerance N s)"
        wait_counters(peer, "puzzlebot", "localisation", lambda c: c.get(refused, 0) >= 200)
        odom.wait("puzzlebot/odom", 300)
        counters = node_info(peer, "puzzlebot", "localisation")["counters"]
        assert "gyro fusion began" not in counters, counters
        # every gyro sample refused under that one reason, none under another
        assert [k for k in counters if k.startswith(imu)] == [refused], counters
        # (a sample or two may be between counted as received and as refused)
        assert 0 <= counters["received puzzlebot/imu"] - counters[refused] <= 2, counters
        lines = _log_lines(group, "localisation", "off the wheels' clock")
        assert len(lines) == 1 and "puzzlebot/imu" in lines[0], lines
        # the offset it names is the gyro's 5 s, less the wheels' own delivery delay (tens of ms
        # on a loaded machine: the wheels' newest stamp is that old when the gyro's arrives)
        offset = float(re.search(r"is ([+-][0-9.]+) s off the wheels' clock", lines[0]).group(1))
        assert offset == pytest.approx(5.0, abs=0.2), lines
        assert max(_heading_errors_deg(odom, truth, 100)) < 1.0


def test_encoder_bridge_replays_a_log_without_its_line_stamped_ahead_of_the_stream(tmp_path):
    """A log can look ahead (the time policy's rule for logs): its one line stamped 0.5 s
    ahead is left out by encoder_bridge, counted, and every other sample reaches localisation
    and is integrated. Before, the line was published and became live localisation's reference
    (0.5 s is within clock_tolerance), and the genuine samples after it were refused."""
    import numpy as np

    t = np.round(np.arange(0.0, 2.0, 0.01), 2)
    t[100] = t[99] + 0.5
    csv = tmp_path / "run.csv"
    csv.write_text("t,wr,wl\n" + "".join(f"{x:.2f},4.2,3.8\n" for x in t))
    with replay_stack(tmp_path / "logs", csv) as (peer, odom):
        bridge = wait_counters(
            peer,
            "puzzlebot",
            "encoder_bridge",
            lambda c: c.get("stamp off its stream", 0) >= 1,
        )
        assert bridge["stamp off its stream"] == 1, bridge
        got = odom.wait("puzzlebot/odom", len(t) - 1, timeout=30)
        info = wait_counters(
            peer,
            "puzzlebot",
            "localisation",
            lambda c: c.get("received puzzlebot/wheels", 0) >= len(t) - 1,
        )
    assert len(got) == len(t) - 1 and info["received puzzlebot/wheels"] == len(t) - 1
    assert not any("rejected" in key for key in info), info

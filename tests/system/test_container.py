"""The container (``odos up --compose``): localisation, tf_tree and joint_states in one process,
odom handed over in-process, give the same odom, tf and joint states, byte for byte, as the three
services as separate processes, and still publish them for other processes."""

from __future__ import annotations

import msgspec
import pytest
from conftest import Recorder, client, service_group, start_router, wait_routed

from schemas import Codec, Header, Time, WheelEncoders

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]

NS = "bot"
SAMPLES = 40


def outputs(tmp_path, services: list[tuple[str, ...]]) -> dict[str, list[bytes]]:
    """Feed the same wheel samples; every odom, tf and joint state the processes publish."""
    with service_group(tmp_path) as group:
        endpoint = start_router(group)
        for name, *extra in services:
            group.start_service(name, "-e", endpoint, "--ns", NS, *extra)
        session = client(endpoint)
        try:
            group.wait_alive(session, NS, ["localisation", "tf_tree", "joint_states"])
            rec = Recorder(session, f"{NS}/**")
            wait_routed(endpoint, f"{NS}/wheels")
            codec = Codec(WheelEncoders)
            pub = session.declare_publisher(f"{NS}/wheels")
            for k in range(SAMPLES):
                msg = WheelEncoders(
                    header=Header(stamp=Time.from_sec(100.0 + 0.01 * k)),
                    # speeds: joint_states integrates them from odom alone, so what it
                    # publishes cannot depend on whether odom or the wheels reach it first
                    right_speed=3.0 + (k % 7) * 0.1,
                    left_speed=2.5,
                )
                pub.put(codec.encode(msg))
            rec.wait(f"{NS}/odom", SAMPLES)
            rec.wait(f"{NS}/joint_states", SAMPLES)
            # a tf from every odom and from every joint state
            rec.wait(f"{NS}/tf", 2 * SAMPLES)
            out = {
                key: sorted(msgspec.msgpack.encode(d) for _, d, _ in rec.get(f"{NS}/{key}"))
                for key in ("odom", "tf", "joint_states")
            }
            rec.close()
        finally:
            session.close()
    return out


def test_the_container_publishes_what_separate_processes_publish(tmp_path):
    apart = outputs(tmp_path / "apart", [("localisation",), ("tf_tree",), ("joint_states",)])
    together = outputs(tmp_path / "together", [("container",)])
    for key in ("odom", "tf", "joint_states"):
        assert len(together[key]) == len(apart[key]), key
        assert together[key] == apart[key], key

"""odos view's page without a browser or Zenoh: the field paths (shared with odos topic echo
and odos plot), the unwrapped heading, the decimation, the bounded buffers, the model fed real
encoded messages, and the HTTP server on a loopback port (the browser tests are in
tests/system/test_web_view.py)."""

from __future__ import annotations

import json
import math
import threading
import urllib.error
import urllib.request

import msgspec
import numpy as np
import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from odos.trajectory.messages import from_odometry
from odos.trajectory.series import (
    DEFAULT_SERIES,
    FieldPathError,
    Unwrap,
    field_value,
    parse_field_path,
    parse_key_field,
    unwrapped_degrees,
)
from odos.web import (
    LiveModel,
    PathTrack,
    SeriesBuffer,
    WebError,
    WebServer,
    decimate,
    parse_http,
)
from odos.web.model import STALE_AFTER_S
from schemas import (
    Codec,
    Header,
    JointState,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Twist,
    TwistWithCovariance,
    Vector3,
)


def odom(x: float, y: float, yaw: float, v: float = 0.0, w: float = 0.0, t: float = 0.0):
    cov = [0.0] * 36
    cov[0], cov[1], cov[6], cov[7] = 4e-4, 1e-4, 1e-4, 9e-4
    return Odometry(
        header=Header(stamp=Time.from_sec(t), frame_id="odom"),
        child_frame_id="base_footprint",
        pose=PoseWithCovariance(
            pose=Pose(
                position=Point(x=x, y=y),
                orientation=Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
            ),
            covariance=cov,
        ),
        twist=TwistWithCovariance(twist=Twist(linear=Vector3(x=v), angular=Vector3(z=w))),
    )


ODOM = Codec(Odometry)


# --- field paths ----------------------------------------------------------------------------------


def test_field_paths_read_dicts_structs_indices_and_the_derived_yaw():
    msg = odom(1.5, -2.0, 2.5, v=0.2)
    assert parse_field_path("twist.twist.linear.x") == ("twist", "twist", "linear", "x")
    assert parse_field_path("velocity[1]") == ("velocity", 1)
    assert field_value(msg, "pose.pose.position.x") == 1.5
    assert field_value(msgspec.to_builtins(msg), "twist.twist.linear.x") == 0.2
    assert field_value(msg, "pose.pose.orientation.yaw") == pytest.approx(2.5)
    assert field_value({"velocity": [3.0, 4.0]}, "velocity[1]") == 4.0
    for bad, what in (("pose..x", "'.'"), ("pose.", "ends"), ("a b", "unexpected"), ("", "empty")):
        with pytest.raises(FieldPathError, match=what):
            parse_field_path(bad)
    with pytest.raises(FieldPathError, match="no field 'q'"):
        field_value(msg, "pose.q")
    with pytest.raises(FieldPathError, match=r"no element \[2\]"):
        field_value({"velocity": [1.0]}, "velocity[2]")


def test_key_field_is_rqt_plots_topic_and_field():
    assert parse_key_field("/puzzlebot/odom:twist.twist.linear.x") == (
        "puzzlebot/odom",
        "twist.twist.linear.x",
    )
    for bad in ("puzzlebot/odom", "puzzlebot/*:x", ":x", "puzzlebot/odom:"):
        with pytest.raises(FieldPathError):
            parse_key_field(bad)


def test_topic_echo_field_uses_the_same_rule():
    from odos.cli.common import CliError
    from odos.cli.topic_cmd import _field

    assert _field({"position": [1.0, 2.0]}, "position[1]") == 2.0
    with pytest.raises(CliError, match="--field pose.x: no field 'x'"):
        _field({"pose": {}}, "pose.x")


@given(st.lists(st.floats(-50, 50), min_size=1, max_size=200))
def test_incremental_unwrap_is_numpys(steps):
    theta = np.cumsum(steps)
    wrapped = np.arctan2(np.sin(theta), np.cos(theta))
    unwrap = Unwrap()
    live = [unwrap(float(a)) for a in wrapped]
    np.testing.assert_allclose(np.degrees(live), unwrapped_degrees(wrapped), atol=1e-9)


# --- decimation and buffers -----------------------------------------------------------------------


@settings(max_examples=examples(200))
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=3000),
    st.integers(1, 300),
)
def test_decimation_keeps_each_columns_extremes_the_ends_and_the_newest(values, buckets):
    v = np.array(values)
    t = np.linspace(0.0, 10.0, len(v))
    td, vd = decimate(t, v, 0.0, 10.0, buckets)
    assert len(td) <= max(len(t), 4 * buckets)
    assert np.all(np.diff(td) > 0)  # a subset, in time order
    idx = np.searchsorted(t, td)
    np.testing.assert_array_equal(t[idx], td)
    np.testing.assert_array_equal(v[idx], vd)
    assert td[-1] == t[-1] and vd[-1] == v[-1]  # the newest, unchanged
    if len(t) > 4 * buckets:
        col = np.clip((t / 10.0 * buckets).astype(int), 0, buckets - 1)
        kept = np.clip((td / 10.0 * buckets).astype(int), 0, buckets - 1)
        for c in np.unique(col):
            assert v[col == c].min() == vd[kept == c].min()
            assert v[col == c].max() == vd[kept == c].max()


def test_series_buffer_is_a_bounded_ring():
    buf = SeriesBuffer(capacity=100)
    for i in range(250):
        buf.append(float(i), float(i) * 2)
    t, v = buf.arrays()
    np.testing.assert_array_equal(t, np.arange(150, 250))
    np.testing.assert_array_equal(v, 2 * np.arange(150, 250))
    assert buf.last() == (249.0, 498.0)
    wt, _ = buf.window(200.0, 210.0)
    np.testing.assert_array_equal(wt, np.arange(200, 211))


def test_path_is_sent_incrementally_and_anew_when_thinned():
    track = PathTrack(capacity=10, min_step=0.01)
    assert track.add(0.0, 0.0) and not track.add(0.001, 0.0)  # too close: not kept
    for i in range(1, 6):
        track.add(i * 0.1, 0.0)
    whole, start, pts = track.since(-1, 0)
    assert whole and start == 0 and len(pts) == 6
    gen, seq = track.generation, track.next_seq
    track.add(0.7, 0.0)
    whole, start, pts = track.since(gen, seq)
    assert not whole and start == 6 and pts == [(0.7, 0.0)]
    for i in range(8, 20):
        track.add(i * 0.1, 0.0)
    whole, _, pts = track.since(gen, seq + 1)
    assert (
        whole and len(pts) <= 11 and pts[-1] == (19 * 0.1, 0.0)
    )  # thinned: the page takes it anew


# --- the model ------------------------------------------------------------------------------------


def test_the_page_and_odos_plot_agree_on_fields_units_and_the_unwrapped_heading():
    model = LiveModel("puzzlebot")
    msgs = [odom(0.01 * k, 0.02 * k, 0.05 * k, v=0.1, w=0.5, t=k * 0.01) for k in range(300)]
    for k, m in enumerate(msgs):  # 300 x 0.05 rad: three times through +-180 deg
        model.on_sample("odom", "puzzlebot/odom", ODOM.encode(m), 1000.0 + k * 0.01)
    series = {s["name"]: s for s in model.series_window("puzzlebot", 999.0, 1004.0, 4000)}
    traj = from_odometry([msgspec.to_builtins(m) for m in msgs], "odom")
    np.testing.assert_allclose(series["x"]["v"], traj.x, atol=1e-6)
    np.testing.assert_allclose(series["y"]["v"], traj.y, atol=1e-6)
    np.testing.assert_allclose(series["yaw"]["v"], unwrapped_degrees(traj.theta), atol=1e-5)
    assert series["yaw"]["v"][-1] == pytest.approx(math.degrees(0.05 * 299), abs=1e-4)
    np.testing.assert_allclose(series["v"]["v"], traj.v)
    from odos.plotting.figures import POSE_LABELS

    assert tuple(series[n]["label"] for n in ("x", "y", "yaw")) == POSE_LABELS
    assert [s["name"] for s in model.series_window("puzzlebot", 0, 1, 10)] == [
        s.name for s in DEFAULT_SERIES
    ]


def test_odos_plot_reads_the_pages_wheel_series_from_joint_states():
    """odos plot's default live figures include the page's two wheel speeds, by their stamps."""
    from odos.cli.plot_cmd import WHEEL_SERIES, _wheel_speeds

    names = [s.name for s in DEFAULT_SERIES if s.topic == "joint_states"]
    assert list(WHEEL_SERIES) == names
    rows = {
        "joints": [
            msgspec.to_builtins(
                JointState(
                    header=Header(stamp=Time(sec=10, nanosec=k * 10_000_000)),
                    name=["r", "l"],
                    velocity=[3.0 + k, -2.0],
                )
            )
            for k in range(5)
        ]
        + [{"velocity": [1.0, 1.0]}]  # no stamp: skipped
    }
    got = _wheel_speeds(rows, threading.Lock())
    np.testing.assert_allclose(got["wheel_right"][0], [10.0, 10.01, 10.02, 10.03, 10.04])
    np.testing.assert_allclose(got["wheel_right"][1], [3.0, 4.0, 5.0, 6.0, 7.0])
    np.testing.assert_allclose(got["wheel_left"][1], [-2.0] * 5)


def test_model_tracks_frames_goes_stale_and_counts_bad_input():
    model = LiveModel("robot1")
    tf = TFMessage(
        transforms=[
            TransformStamped(
                header=Header(frame_id="robot1/odom"),
                child_frame_id="robot1/base_footprint",
                transform=Transform(),
            )
        ]
    )
    raw = Codec(TFMessage).encode(tf)
    for k in range(20):
        model.on_sample("tf", "robot1/tf", raw, 100.0 + k * 0.01)
    (row,) = model.tf_rows("robot1", 100.2)
    assert row["parent"] == "robot1/odom" and not row["stale"]
    assert row["rate"] == pytest.approx(100.0, rel=1e-6)
    (row,) = model.tf_rows("robot1", 100.19 + STALE_AFTER_S + 0.01)
    assert row["stale"]
    model.on_sample("odom", "robot1/odom", b"\xc1garbage", 101.0)
    model.on_sample("joint_states", "robot1/joint_states", b"\x93", 101.0)
    assert sum(model.status()["rejected"].values()) == 2
    assert model.namespaces() == ["robot1"]
    js = JointState(name=["r", "l"], velocity=[3.0, -2.0])
    model.on_sample("joint_states", "robot1/joint_states", Codec(JointState).encode(js), 102.0)
    series = {s["name"]: s for s in model.series_window("robot1", 101.5, 102.5, 100)}
    assert series["wheel_right"]["last"][1] == 3.0 and series["wheel_left"]["last"][1] == -2.0


def test_added_fields_read_any_key_and_say_what_is_wrong():
    model = LiveModel()
    model.add_field("puzzlebot/odom:twist.twist.angular.z")
    model.add_field("custom/thing:data.value")
    model.add_field("custom/thing:data.missing")
    model.on_sample("odom", "puzzlebot/odom", ODOM.encode(odom(0, 0, 0, w=0.7)), 1.0)
    model.on_sample("user", "custom/thing", msgspec.msgpack.encode({"data": {"value": 5}}), 1.0)
    by = {s["name"]: s for s in model.series_window("puzzlebot", 0.0, 2.0, 100)}
    assert by["puzzlebot/odom:twist.twist.angular.z"]["last"][1] == 0.7
    assert by["custom/thing:data.value"]["last"][1] == 5.0
    assert "no field 'missing'" in by["custom/thing:data.missing"]["error"]
    assert model.user_keys() == {"puzzlebot/odom", "custom/thing"}
    assert model.remove_field("custom/thing:data.missing")


def test_path_breaks_on_a_jump_such_as_set_pose():
    model = LiveModel()
    for k in range(10):
        model.on_sample("odom", "puzzlebot/odom", ODOM.encode(odom(0.01 * k, 0, 0)), k)
    cursor: dict = {}
    f = model.frame("puzzlebot", cursor, 10.0, 30.0, 400)
    assert f["paths"]["odom"]["whole"] and len(f["paths"]["odom"]["points"]) == 10
    model.on_sample("odom", "puzzlebot/odom", ODOM.encode(odom(5.0, 5.0, 0)), 11)
    f = model.frame("puzzlebot", cursor, 11.0, 30.0, 400)
    assert f["paths"]["odom"]["whole"] and f["paths"]["odom"]["points"] == [[5.0, 5.0]]
    assert f["pose"]["cov"] == [4e-4, 1e-4, 9e-4]


# --- the server -----------------------------------------------------------------------------------


@pytest.fixture
def web():
    model = LiveModel()
    for k in range(50):
        model.on_sample("odom", "puzzlebot/odom", ODOM.encode(odom(0.01 * k, 0, 0)), 1e9 + k)
    server = WebServer(model, "127.0.0.1", 0)
    server.start()
    yield server
    server.stop()


def get(url: str, headers: dict | None = None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers, exc.read()


def post(url: str, body: dict, headers: dict | None = None):
    req = urllib.request.Request(
        url,
        data=json.dumps(body).encode(),
        headers={"Content-Type": "application/json"} | (headers or {}),
        method="POST",
    )
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_every_asset_ships_in_the_package(web):
    status, headers, body = get(web.url)
    assert status == 200 and b"odos view" in body
    for src in ("/static/uplot/uPlot.iife.min.js", "/static/app.js", "/static/app.css"):
        assert src.encode() in body
        status, _, asset = get(web.url.rstrip("/") + src)
        assert status == 200 and len(asset) > 1000
    assert b"http://" not in body.replace(b"http://www.w3.org", b"")  # no CDN, nothing remote
    status, _, version = get(web.url + "static/uplot/VERSION")
    assert b"1.6.32" in version and b"MIT" in version
    # the page caps each path at what the server keeps of it (PathTrack's capacity)
    status, _, config = get(web.url + "api/config")
    assert json.loads(config)["path_points"] == PathTrack().capacity == 20_000


def test_stream_sends_the_path_then_only_what_follows(web):
    req = urllib.request.urlopen(web.url + "api/stream?width=300&window=100", timeout=5)
    lines = []
    while len([x for x in lines if x.startswith("data:")]) < 1:
        lines.append(req.readline().decode().strip())
    req.close()
    event_id = next(x for x in lines if x.startswith("id:"))[4:].strip()
    frame = json.loads(next(x for x in lines if x.startswith("data:"))[5:])
    assert frame["paths"]["odom"]["whole"] and len(frame["paths"]["odom"]["points"]) == 50
    web.model.on_sample("odom", "puzzlebot/odom", ODOM.encode(odom(0.6, 0, 0)), 1e9 + 51)
    req = urllib.request.Request(web.url + "api/stream", headers={"Last-Event-ID": event_id})
    with urllib.request.urlopen(req, timeout=5) as r:
        line = ""
        while not line.startswith("data:"):
            line = r.readline().decode()
    frame = json.loads(line[5:])
    assert not frame["paths"]["odom"]["whole"]
    assert (
        frame["paths"]["odom"]["points"] == [[0.6, 0.0]] and frame["paths"]["odom"]["start"] == 50
    )


def test_access_rules(web):
    status, _, _ = get(web.url, {"Host": "evil.example:8080"})  # DNS rebinding
    assert status == 403
    status, body = post(web.url + "api/set_pose", {"x": 1, "y": 2, "yaw": 0})
    assert status == 403 and "set_pose" in body["error"]  # no set_pose handed in: refused
    status, body = post(
        web.url + "api/fields", {"spec": "a/b:c"}, {"Origin": "http://evil.example"}
    )
    assert status == 403
    status, body = post(web.url + "api/fields", {"spec": "nokey"})
    assert status == 400 and "KEY:FIELD" in body["error"]
    status, body = post(web.url + "api/fields", {"spec": "puzzlebot/odom:pose.pose.position.z"})
    assert status == 200 and body["added"]["key"] == "puzzlebot/odom"


def test_a_token_guards_every_request_when_required():
    server = WebServer(LiveModel(), "127.0.0.1", 0, require_token=True)
    server.start()
    try:
        assert "?token=" in server.url
        assert get(server.url.split("?")[0])[0] == 403
        status, headers, _ = get(server.url)
        assert status == 200 and "odos_token=" in headers["Set-Cookie"]
        cookie = headers["Set-Cookie"].split(";")[0]
        assert get(server.url.split("?")[0] + "api/config", {"Cookie": cookie})[0] == 200
        assert get(server.url.split("?")[0] + "api/config", {"Cookie": "odos_token=x"})[0] == 403
    finally:
        server.stop()


def test_set_pose_goes_through_the_callable_with_numbers_only():
    calls = []
    model = LiveModel()
    model.on_sample("odom", "puzzlebot/odom", ODOM.encode(odom(0, 0, 0)), 1.0)
    server = WebServer(model, "127.0.0.1", 0, set_pose=lambda *a: calls.append(a) or "ok")
    server.start()
    try:
        assert post(server.url + "api/set_pose", {"x": 1, "y": 2, "yaw": 0.5}) == (
            200,
            {"result": "ok"},
        )
        assert calls == [("puzzlebot", 1.0, 2.0, 0.5)]
        status, body = post(server.url + "api/set_pose", {"x": "nan", "y": 2, "yaw": 0})
        assert status == 400 and "finite" in body["error"]
        status, body = post(server.url + "api/set_pose", {"ns": "ghost", "x": 1, "y": 2, "yaw": 0})
        assert status == 400 and "ghost" in body["error"]
        assert len(calls) == 1
    finally:
        server.stop()


def test_http_spec():
    assert parse_http("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_http("[::1]:9000") == ("::1", 9000)
    with pytest.raises(WebError, match="HOST:PORT"):
        parse_http("8080")


def test_series_stream_sends_each_bucket_once_and_adds_up_to_the_whole_decimation():
    from odos.web.buffers import decimate_aligned
    from odos.web.model import Series

    s = Series("puzzlebot/odom", "pose.pose.position.x", "x", "m", "position")
    rng = np.random.default_rng(3)
    sent: dict = {}
    held_t: list = []
    held_v: list = []
    tail = {"t": [], "v": []}
    window, width = 10.0, 200
    t = 1000.0
    for frame in range(40):  # 4 s of 100 Hz, a frame every 0.1 s
        for _ in range(10):
            t += 0.01
            s.feed(t, {"pose": {"pose": {"position": {"x": float(rng.normal())}}}})
        out = s.stream(sent, t, window, width)
        assert out["reset"] == (frame == 0)
        assert not set(out["append"]["t"]) & set(held_t)  # nothing sent twice
        held_t += out["append"]["t"]
        held_v += out["append"]["v"]
        tail = out["tail"]
        assert len(out["append"]["t"]) + len(tail["t"]) < 80  # an update is small
    bt, bv = s.buffer.window(t - window, t)
    wt, wv, _ = decimate_aligned(bt, bv, window / (width // 2))
    np.testing.assert_allclose(held_t + tail["t"], np.round(wt, 3))
    np.testing.assert_allclose(held_v + tail["v"], np.round(wv, 6))


def test_a_bad_http_address_stops_odos_view_before_anything_starts():
    from conftest import odos_cli

    pytest.importorskip("foxglove", reason="odos view needs the view extra")
    proc = odos_cli("view", "--http", "8080", "-e", "tcp/127.0.0.1:1", timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--http '8080'" in proc.stderr, proc.stderr


def test_only_an_operator_may_set_pose_in_secure_mode():
    from argparse import Namespace

    from odos.cli.view_web import may_set_pose

    assert may_set_pose(Namespace(secure=None, identity="monitor"))
    assert not may_set_pose(Namespace(secure="certs", identity="monitor"))
    assert may_set_pose(Namespace(secure="certs", identity="operator"))

"""odos view's page in a real browser: Debian's headless Chromium through Selenium (the driver
is /usr/bin/chromedriver; nothing is downloaded), against a running `odos up` (router, the
four services, the simulated Puzzlebot driving its 1 m square, here at 0.5 m/s).

Skipped, with the reason, where Chromium, its driver or selenium is missing (.ci/run installs
them first)."""

from __future__ import annotations

import contextlib
import io
import math
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import psutil
import pytest
import zenoh
from conftest import Recorder, client, free_port, odos_popen, service_group

from odos.tf import parse_urdf, read_robot_description
from schemas import (
    Codec,
    Header,
    Odometry,
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    TFMessage,
    Time,
    Transform,
    TransformStamped,
    Vector3,
)

ODOM, TF = Codec(Odometry), Codec(TFMessage)

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
if not (os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)):
    pytest.skip(
        f"no Chromium ({CHROMIUM}) or chromedriver ({CHROMEDRIVER}): "
        "apt-get install chromium chromium-driver",
        allow_module_level=True,
    )

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(240)]
SQUARE_SIDE = 1.0


def wait_for(what: str, condition, timeout: float = 40.0, every: float = 0.1):
    """Until condition() is truthy (a fact on the page or the bus), returning it."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what}: not within {timeout} s")
        time.sleep(every)


def wait_line(path: Path, text: str, proc: subprocess.Popen, timeout: float = 60.0) -> str:
    def seen():
        if proc.poll() is not None:
            raise RuntimeError(f"exited {proc.returncode}: {path.read_text()[-2000:]}")
        for line in path.read_text().splitlines():
            if text in line:
                return line
        return None

    return wait_for(f"{text!r} in {path.name}", seen, timeout, 0.2)


def stop(proc: subprocess.Popen, sig=signal.SIGINT) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    """`odos up` on a free port; its output goes to a file (never a pipe nobody reads)."""
    tmp = tmp_path_factory.mktemp("up")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp / "up.out"
    proc = odos_popen(
        "up",
        "-l",
        endpoint,
        "--log-dir",
        str(tmp / "logs"),
        "-p",
        "encoder_bridge.linear_speed=0.5",
        "-p",
        "encoder_bridge.angular_speed=2.0",
        stdout=out.open("w"),
        stderr=subprocess.STDOUT,
    )
    try:
        wait_line(out, "Hz", proc)  # the first live pose line
        yield endpoint, proc
    finally:
        stop(proc)


def start_view(tmp: Path, endpoint: str, http_port: int) -> tuple[subprocess.Popen, str, Path]:
    out = tmp / f"view-{time.monotonic_ns()}.out"
    proc = odos_popen(
        "view",
        "--port",
        str(free_port()),
        "--http",
        f"127.0.0.1:{http_port}",
        "-e",
        endpoint,
        stdout=out.open("w"),
        stderr=subprocess.STDOUT,
    )
    line = wait_line(out, "page on", proc)
    return proc, line.split("page on", 1)[1].strip(), out


@pytest.fixture(scope="module")
def view(up, tmp_path_factory):
    endpoint, _ = up
    proc, url, _ = start_view(tmp_path_factory.mktemp("view"), endpoint, free_port())
    yield url
    stop(proc, signal.SIGTERM)


def chromium():
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1400",
        "--force-device-scale-factor=1",
        # no JIT: compiled code, which grows as V8 warms up whatever the data, stays out of the
        # page's heap, so the memory test sees the page's data alone
        "--js-flags=--jitless",
    ):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


@pytest.fixture(scope="module")
def browser():
    driver = chromium()
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def page(browser, view):
    browser.get(view)
    wait_for(
        "the first plotted x", lambda: js(browser, "return odosView.lastPlotted('x')") is not None
    )
    return browser


def js(driver, script: str, *args):
    return driver.execute_script(script, *args)


def console_errors(driver) -> list:
    return [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def frames_on_page(driver) -> dict:
    return js(
        driver,
        "return Object.fromEntries(Array.from(document.querySelectorAll('#tf tbody tr'))"
        ".map(tr => [tr.dataset.frame, tr.className === 'stale']))",
    )


def process_of(up_proc: subprocess.Popen, module: str) -> psutil.Process:
    """The child of our own `odos up` that runs ``python -m <module>`` (an argument of its
    own: odos up's fork server names ``<module>.service`` among the modules it imported)."""
    for child in psutil.Process(up_proc.pid).children(recursive=True):
        try:
            if module in child.cmdline():
                return child
        except psutil.NoSuchProcess:
            continue
    raise LookupError(module)


def test_page_lists_the_urdf_frames_plots_added_fields_and_logs_no_error(page):
    model = parse_urdf(read_robot_description())
    links = {j.child for j in model.joints.values()} | {model.root}
    frames = wait_for(
        "every URDF frame in the TF tree", lambda: frames_on_page(page).keys() >= links
    )
    assert frames
    rows = frames_on_page(page)
    assert not any(rows[f] for f in links), rows  # all fresh while the robot drives
    parents = js(
        page,
        "return Object.fromEntries(Array.from(document.querySelectorAll('#tf tbody tr'))"
        ".map(tr => [tr.dataset.frame, tr.children[1].textContent]))",
    )
    assert parents["base_footprint"] == "odom" and parents["base_link"] == "base_footprint"
    # a field typed as `odos topic echo --field` spells it, on its own plot
    box = page.find_element("id", "field")
    box.send_keys("puzzlebot/odom:twist.twist.linear.x")
    page.find_element("css selector", "#add-field button").click()
    name = "puzzlebot/odom:twist.twist.linear.x"
    v = wait_for(
        "the added field plotted", lambda: js(page, f"return odosView.lastPlotted('{name}')")
    )
    assert -1.0 <= v <= 1.0
    nodes = wait_for(
        "the nodes table",
        lambda: js(
            page,
            "return Array.from(document.querySelectorAll('#nodes tbody tr'))"
            ".map(tr => tr.dataset.service)",
        ),
    )
    assert {"encoder_bridge", "localisation", "tf_tree", "joint_states"} <= set(nodes)
    assert console_errors(page) == []


def to_square(x: float, y: float, side: float = SQUARE_SIDE) -> float:
    """Distance from (x, y) to the square's outline, (0, 0) to (side, side)."""
    dx, dy = max(-x, 0.0, x - side), max(-y, 0.0, y - side)
    if dx or dy:
        return math.hypot(dx, dy)
    return min(x, side - x, y, side - y)


def tenths_covered(points, side: float = SQUARE_SIDE, near: float = 0.08) -> dict[str, set]:
    """Per side of the square, which tenths of its length have a point within ``near``."""
    sides = {
        "bottom": (lambda x, y: abs(y) < near, lambda x, y: x),
        "right": (lambda x, y: abs(x - side) < near, lambda x, y: y),
        "top": (lambda x, y: abs(y - side) < near, lambda x, y: x),
        "left": (lambda x, y: abs(x) < near, lambda x, y: y),
    }
    return {
        name: {
            int(along(x, y) / side * 10) for x, y in points if on(x, y) and 0 <= along(x, y) < side
        }
        for name, (on, along) in sides.items()
    }


def test_pause_time_window_and_zoom(page):
    def x_range():
        return js(
            page,
            "const u = odosView.state.charts.position.plot;"
            "return [u.scales.x.min, u.scales.x.max, u.data[0].length]",
        )

    def frames():
        return js(page, "return odosView.state.frames")

    page.find_element("id", "pause").click()
    frozen, n = x_range(), frames()
    wait_for("frames while paused", lambda: frames() > n + 5)
    assert x_range() == frozen  # paused: the plots stand still while data keeps coming
    page.find_element("id", "pause").click()
    wait_for("moving again", lambda: x_range() != frozen)
    from selenium.webdriver.support.ui import Select

    Select(page.find_element("id", "window")).select_by_value("10")
    wait_for("a 10 s window", lambda: abs(x_range()[1] - x_range()[0] - 10) < 0.01)
    # drag-zoom: the zoomed span comes decimated from the server again, and stays put
    js(
        page,
        "odosView.state.charts.position.plot.setSelect({left: 100, width: 200, top: 0, height: 5})",
    )
    wait_for("zoomed", lambda: js(page, "return odosView.state.zoom") is not None)
    zoom = js(page, "return odosView.state.zoom")

    def zoomed():
        lo, hi, _ = x_range()
        return abs(lo - zoom[0]) < 1e-6 and abs(hi - zoom[1]) < 1e-6

    wait_for("the zoomed span shown", zoomed)
    n = frames()
    wait_for("frames while zoomed", lambda: frames() > n + 5)
    assert zoomed() and 0 < zoom[1] - zoom[0] < 10
    page.find_element("id", "live").click()
    wait_for("live again", lambda: not zoomed())
    Select(page.find_element("id", "window")).select_by_value("30")
    wait_for("a 30 s window", lambda: abs(x_range()[1] - x_range()[0] - 30) < 0.01)


def test_path_pixels_follow_the_simulators_square(page):
    from PIL import Image

    def lap_done():
        points = js(page, "return odosView.path('odom').filter(q => q[0] !== null)")
        return all(len(b) == 10 for b in tenths_covered(points).values())

    wait_for("a whole lap of the square on the page", lap_done, timeout=90)
    canvas = page.find_element("id", "xy")
    # the transform of the very frame in the picture: read it, take the picture, read it again
    for _ in range(10):
        before = js(page, "return odosView.state.xy")
        png = canvas.screenshot_as_png
        if js(page, "return odosView.state.xy") == before:
            break
    image = Image.open(io.BytesIO(png)).convert("RGB")
    image.save(Path(os.environ.get("ODOS_TEST_SHOTS", "/tmp")) / "odos_view_path.png")
    scale, ox, oy = before["scale"], before["ox"], before["oy"]
    ratio = image.width / canvas.size["width"]
    blue = []
    for py in range(image.height):
        for px in range(image.width):
            r, g, b = image.getpixel((px, py))
            if b > 140 and b - r > 90 and abs(g - 119) < 50:  # odom's #1f77b4, anti-aliased
                blue.append(((px / ratio - ox) / scale, (oy - py / ratio) / scale))
    assert len(blue) > 500, f"{len(blue)} path pixels"
    near = [to_square(x, y) < 0.08 for x, y in blue]
    assert sum(near) / len(near) > 0.97, f"{sum(near)} of {len(near)} path pixels on the square"
    # and the pixels cover every side (but where the robot's outline is drawn over the path)
    for name, tenths in tenths_covered(blue).items():
        assert len(tenths) >= 8, f"{name} side: path pixels in tenths {sorted(tenths)}"


def test_plotted_last_x_is_odoms_and_a_stale_frame_turns_stale(page, up):
    endpoint, up_proc = up
    session = client(endpoint)
    odom = Recorder(session, "puzzlebot/odom")
    bridge = process_of(up_proc, "services.encoder_bridge")
    try:
        odom.wait("puzzlebot/odom", 5)
        # the wheels stop: odom stops, odom -> base_footprint goes stale. (odos up kills a
        # service frozen for 4 s and restarts it: every check here takes less than that.)
        bridge.suspend()

        def plotted_is_odoms():
            last = odom.get("puzzlebot/odom")[-1][1]["pose"]["pose"]["position"]
            x, y = (js(page, f"return odosView.lastPlotted('{k}')") for k in ("x", "y"))
            return abs(x - last["x"]) < 1e-3 and abs(y - last["y"]) < 1e-3

        wait_for("the plotted x and y equal odom's last within 1 mm", plotted_is_odoms, 3.0)
        wait_for("base_footprint stale", lambda: frames_on_page(page).get("base_footprint"))
        rows = frames_on_page(page)
        assert rows["wheel_left_link"] and rows["wheel_right_link"]  # joint_states stopped too
        assert not rows["base_link"] and not rows["chassis"]  # static frames never go stale
        cls = js(
            page, "return document.querySelector('#tf tr[data-frame=base_footprint]').className"
        )
        assert cls == "stale"
        colour = js(
            page,
            "return getComputedStyle(document.querySelector("
            "'#tf tr[data-frame=base_footprint] td')).color",
        )
        assert colour == "rgb(204, 0, 0)"  # red
    finally:
        with contextlib.suppress(psutil.NoSuchProcess):  # odos up restarted it meanwhile
            bridge.resume()
        odom.close()
        session.close()
    wait_for("base_footprint fresh again", lambda: not frames_on_page(page).get("base_footprint"))


def test_set_pose_from_the_page_moves_odom(page, up):
    endpoint, _ = up
    assert js(page, "return document.getElementById('set-pose').hidden") is False
    session = client(endpoint)
    odom = Recorder(session, "puzzlebot/odom")
    try:
        for field, value in (("sp-x", "5"), ("sp-y", "-3"), ("sp-yaw", "1.5")):
            box = page.find_element("id", field)
            box.clear()
            box.send_keys(value)
        page.find_element("css selector", "#set-pose button").click()
        result = wait_for(
            "set_pose's answer on the page",
            lambda: page.find_element("id", "sp-result").text,
        )
        assert result.startswith("pose set"), result

        def moved():
            for _, data, _ in odom.get("puzzlebot/odom"):
                p = data["pose"]["pose"]["position"]
                if abs(p["x"] - 5) < 0.2 and abs(p["y"] + 3) < 0.2:
                    return True
            return False

        wait_for("odom near (5, -3)", moved, timeout=10)
        wait_for(
            "the page's pose near (5, -3)",
            lambda: js(page, "const p = odosView.state.pose; return p && Math.abs(p.x - 5) < 0.2"),
        )
    finally:
        odom.close()
        session.close()
    assert console_errors(page) == []


def test_a_robot_selector_when_several_namespaces_are_live(page, up, tmp_path):
    endpoint, _ = up
    assert js(page, "return document.getElementById('robot-box').hidden") is True
    with service_group(tmp_path) as group:
        for name in ("encoder_bridge", "localisation"):
            group.start_service(name, "-e", endpoint, "--ns", "robot2")
        wait_for(
            "the selector, with both robots",
            lambda: js(
                page,
                "const s = document.getElementById('robot');"
                "return !document.getElementById('robot-box').hidden &&"
                " Array.from(s.options).map(o => o.value).join() === 'puzzlebot,robot2'",
            ),
        )
        from selenium.webdriver.support.ui import Select

        Select(page.find_element("id", "robot")).select_by_value("robot2")
        wait_for(
            "robot2's pose and plots",
            lambda: (
                page.find_element("id", "pose").text.startswith("robot2:")
                and js(page, "return odosView.lastPlotted('x')") is not None
            ),
        )
        Select(page.find_element("id", "robot")).select_by_value("puzzlebot")
        wait_for(
            "puzzlebot again", lambda: page.find_element("id", "pose").text.startswith("puzzlebot:")
        )
    assert console_errors(page) == []


PATH_CAP = 300  # the page's cap on each path here (?path_points=), the server's is 20,000


def heap_and_dom(driver, readings: int = 5) -> tuple[int, int, int]:
    """The page's JavaScript heap after a forced collection (what it retains, not its garbage),
    its DOM nodes alive (Chromium's count) and the document's elements. The heap is the least of
    ``readings``, each after the page handled one more stream frame: a frame still queued or
    being handled (the nodes table's every 2 s is ~100 kB) is alive at a collection now and then
    (+80-250 kB seen in one reading of eight), what the page keeps is alive in every one."""
    heaps = []
    for _ in range(readings):
        frames = js(driver, "return odosView.state.frames")
        wait_for(
            "the page's next frame", lambda n=frames: js(driver, "return odosView.state.frames") > n
        )
        driver.execute_cdp_cmd("HeapProfiler.collectGarbage", {})
        driver.execute_cdp_cmd("HeapProfiler.collectGarbage", {})  # what the first one released
        heaps.append(driver.execute_cdp_cmd("Runtime.getHeapUsage", {})["usedSize"])
    nodes = driver.execute_cdp_cmd("Memory.getDOMCounters", {})["nodes"]
    return min(heaps), nodes, js(driver, "return document.getElementsByTagName('*').length")


def test_page_memory_stays_flat_while_its_caps_overflow(browser, view, up):
    """A fast stream (odom 1 cm apart, as fast as the bus takes it) overflows the page's path
    cap and its 2 s series window again and again: what the page retains after a forced GC, and
    its DOM, are the same after 12 more overflows as after the first two."""
    endpoint, _ = up
    session = client(endpoint)
    odom_pub = session.declare_publisher(
        "fast/odom", congestion_control=zenoh.CongestionControl.BLOCK
    )
    tf_pub = session.declare_publisher("fast/tf", congestion_control=zenoh.CongestionControl.BLOCK)
    sent = {"k": 0, "x": 0.0}

    def burst(points: int) -> None:
        for _ in range(points):
            a = sent["k"] * 0.01  # 1 cm along a 1 m circle: every point is a path point
            x, y, q = math.sin(a), 1 - math.cos(a), {"z": math.sin(a / 2), "w": math.cos(a / 2)}
            stamp = Time.from_sec(time.time())
            odom_pub.put(
                ODOM.encode(
                    Odometry(
                        header=Header(stamp=stamp, frame_id="odom"),
                        child_frame_id="base_footprint",
                        pose=PoseWithCovariance(
                            pose=Pose(position=Point(x=x, y=y), orientation=Quaternion(**q))
                        ),
                    )
                )
            )
            if sent["k"] % 20 == 0:  # a TF row on the page too
                tf_pub.put(
                    TF.encode(
                        TFMessage(
                            transforms=[
                                TransformStamped(
                                    header=Header(stamp=stamp, frame_id="odom"),
                                    child_frame_id="base_footprint",
                                    transform=Transform(translation=Vector3(x=x, y=y)),
                                )
                            ]
                        )
                    )
                )
            sent["k"], sent["x"] = sent["k"] + 1, x

    def settled() -> bool:
        """The page holds everything sent, and its 2 s window has passed the burst."""
        return js(
            browser,
            "const s = odosView.state; return s.pose !== null && Math.abs(s.pose.x - arguments[0])"
            " < 1e-9 && Object.entries(s.store).every(([k, b]) => k.includes(':') || !b.t.length)"
            " && document.querySelectorAll('#tf tbody tr').length === 1",
            sent["x"],
        )

    original = browser.current_window_handle
    browser.switch_to.new_window("tab")
    try:
        browser.get(f"{view}?ns=fast&window=2&path_points={PATH_CAP}")
        burst(2 * PATH_CAP)
        wait_for("the page past its first two overflows", settled)
        heap1, nodes1, elements1 = heap_and_dom(browser)
        burst(12 * PATH_CAP)
        wait_for("the page past 12 more overflows", settled)
        heap2, nodes2, elements2 = heap_and_dom(browser)
        # the page before kept every path point: 3,600 more, +160 kB on 1.07 MB (15 %)
        assert heap2 <= heap1 * 1.03, f"retained heap {heap1} -> {heap2} B"
        assert elements2 == elements1, (elements1, elements2)
        assert nodes2 <= nodes1 * 1.02, f"DOM nodes {nodes1} -> {nodes2}"
        sizes = js(browser, "return odosView.sizes()")
        assert sizes["path"] <= sizes["path_cap"] == PATH_CAP, sizes
        assert console_errors(browser) == []
    finally:
        browser.close()
        browser.switch_to.window(original)
        session.close()


def test_page_continues_after_odos_view_is_killed_and_restarted(browser, up, tmp_path):
    endpoint, _ = up
    port = free_port()
    proc, url, _ = start_view(tmp_path, endpoint, port)
    original = browser.current_window_handle
    browser.switch_to.new_window("tab")  # the module's browser: no second Chromium to start
    driver = browser
    try:
        driver.get(url)
        wait_for("data", lambda: js(driver, "return odosView.lastPlotted('x')") is not None)
        js(driver, "window.sameDocument = 'yes'")  # gone if the page were reloaded
        epoch = js(driver, "return odosView.state.epoch")
        proc.kill()  # no goodbye: the connection just drops
        proc.wait(10)
        wait_for(
            "the page notices", lambda: "reconnecting" in driver.find_element("id", "conn").text
        )
        proc, _, _ = start_view(tmp_path, endpoint, port)
        wait_for(
            "a frame from the new odos view",
            lambda: js(driver, "return odosView.state.epoch") not in (epoch, ""),
            timeout=60,
        )
        frames = js(driver, "return odosView.state.frames")
        wait_for(
            "frames keep coming",
            lambda n=frames: js(driver, "return odosView.state.frames") > n + 3,
        )
        assert driver.find_element("id", "conn").text == "live"
        assert js(driver, "return window.sameDocument") == "yes"  # no reload
        wait_for(
            "the path again", lambda: js(driver, "return odosView.state.paths.odom.length") > 5
        )
        assert js(driver, "return odosView.lastPlotted('x')") is not None
    finally:
        browser.close()
        browser.switch_to.window(original)
        stop(proc, signal.SIGTERM)

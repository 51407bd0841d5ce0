"""odos view's page: what it costs the view process per robot, and its memory over a long run.

Robots' odom, tf and joint_states at 100 Hz each (synthetic, from this process) through a real
router into a real `odos view`, with a page client reading the live stream (what a browser's
EventSource receives: the path increments, the series decimated to 800 px, the TF tree and the
nodes), one with a 30 s and one with a 10 min window, and Debian's headless Chromium on the page
when installed (its JavaScript heap after a forced collection, through the DevTools protocol:
what the page retains, not its garbage; and its DOM nodes). Baseline in the same run: the same
view with the page off (`--http off`, Foxglove only). CPU is the view process's own (user +
system, every thread), divided by the odom messages published; memory is its resident set (and
the page's heap) at 60 s, 120 s, 300 s and the end; the view's growth is from 300 s, when every
bound has been reached, the page's from 120 s (its path is preallocated at its cap; by then
the series hold their window and V8 has compiled the page's code).

  python -m bench.web                        (the figures of the README: 10 minutes at 4 robots)
  python -m bench.web --duration 60 --robots 1
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import threading
import time
import urllib.request

import psutil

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

from .common import ROOT, Cluster, free_port, save, session, table

RATE_HZ = 100.0


def namespaces(robots: int) -> list[str]:
    return ["puzzlebot"] + [f"robot{k}" for k in range(2, robots + 1)]


class Traffic:
    """odom + tf + joint_states of each robot at 100 Hz, driving circles (1 m, 0.2 m/s)."""

    def __init__(self, endpoint: str, robots: int):
        self.s = session(endpoint)
        self.ns = namespaces(robots)
        self.pubs = {
            ns: {k: self.s.declare_publisher(f"{ns}/{k}") for k in ("odom", "tf", "joint_states")}
            for ns in self.ns
        }
        self.codecs = {"odom": Codec(Odometry), "tf": Codec(TFMessage), "js": Codec(JointState)}
        self.sent = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _messages(self, ns: str, t: float):
        a = 0.2 * t  # rad along a 1 m circle
        x, y, yaw = math.sin(a), 1 - math.cos(a), a
        q = Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        stamp = Time.from_sec(time.time())
        cov = [1e-9] * 36
        cov[0], cov[7], cov[35] = 1e-4 * (1 + t), 1e-4 * (1 + t), 1e-3
        odom = Odometry(
            header=Header(stamp=stamp, frame_id="odom"),
            child_frame_id="base_footprint",
            pose=PoseWithCovariance(
                pose=Pose(position=Point(x=x, y=y), orientation=q), covariance=cov
            ),
            twist=TwistWithCovariance(twist=Twist(linear=Vector3(x=0.2), angular=Vector3(z=0.2))),
        )
        tf = TFMessage(
            transforms=[
                TransformStamped(
                    header=Header(stamp=stamp, frame_id="odom"),
                    child_frame_id="base_footprint",
                    transform=Transform(translation=Vector3(x=x, y=y), rotation=q),
                )
            ]
        )
        js = JointState(
            header=Header(stamp=stamp),
            name=["wheel_right_joint", "wheel_left_joint"],
            position=[4.0 * t + 0.4, 4.0 * t - 0.4],
            velocity=[4.4, 3.6],
        )
        return odom, tf, js

    def _run(self) -> None:
        start = time.monotonic()
        k = 0
        while not self.stop.is_set():
            t = k / RATE_HZ
            for ns in self.ns:
                odom, tf, js = self._messages(ns, t)
                p = self.pubs[ns]
                p["odom"].put(self.codecs["odom"].encode(odom))
                p["tf"].put(self.codecs["tf"].encode(tf))
                p["joint_states"].put(self.codecs["js"].encode(js))
            self.sent += len(self.ns)
            k += 1
            delay = start + k / RATE_HZ - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def start(self) -> None:
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.s.close()


class Browser:
    """Debian's headless Chromium on the page (when installed): its JavaScript heap after a
    forced collection (HeapProfiler.collectGarbage, then Runtime.getHeapUsage) and its DOM
    nodes (Memory.getDOMCounters), through the DevTools protocol."""

    def __init__(self, url: str):
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        options = webdriver.ChromeOptions()
        options.binary_location = "/usr/bin/chromium"
        for arg in (
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--window-size=1400,1200",
        ):
            options.add_argument(arg)
        self.driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)
        self.driver.get(url)

    def heap_mb(self) -> float:
        """What the page retains: its heap after two forced collections (the second frees
        what the first released), never its garbage; the least of three readings 0.5 s apart,
        so that an update being parsed at that instant is not counted as kept."""
        readings = []
        for k in range(3):
            if k:
                time.sleep(0.5)
            for _ in range(2):
                self.driver.execute_cdp_cmd("HeapProfiler.collectGarbage", {})
            readings.append(self.driver.execute_cdp_cmd("Runtime.getHeapUsage", {})["usedSize"])
        return min(readings) / 1e6

    def dom_nodes(self) -> int:
        return self.driver.execute_cdp_cmd("Memory.getDOMCounters", {})["nodes"]

    def path_points(self) -> int:
        return self.driver.execute_script("return odosView.state.paths.odom.length")

    def close(self) -> None:
        self.driver.quit()


def browser_or_none(url: str):
    import os

    if not (os.path.exists("/usr/bin/chromium") and os.path.exists("/usr/bin/chromedriver")):
        return None
    try:
        return Browser(url)
    except Exception as exc:  # selenium missing, Chromium refusing: the other figures stand
        print(f"no browser for the page's heap ({exc})", file=sys.stderr)
        return None


class PageClient:
    """Reads the page's live stream as a browser would, counting frames and bytes."""

    def __init__(self, url: str, window_s: float):
        self.url = f"{url}api/stream?width=800&window={window_s}"
        self.frames = self.bytes = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                with urllib.request.urlopen(self.url, timeout=10) as r:
                    for line in r:
                        self.bytes += len(line)
                        self.frames += line.startswith(b"data:")
                        if self.stop.is_set():
                            return
            except OSError:
                time.sleep(0.2)


def run_view(endpoint: str, robots: int, duration: float, page: bool) -> dict:
    http_port = free_port()
    view = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "odos.cli",
            "view",
            "--port",
            str(free_port()),
            "--http",
            f"127.0.0.1:{http_port}" if page else "off",
            "-e",
            endpoint,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        wanted = "page on" if page else "Foxglove WebSocket server"
        line = ""
        while wanted not in line:
            line = view.stdout.readline()
            if not line and view.poll() is not None:
                raise RuntimeError(f"odos view exited {view.returncode}")
        traffic = Traffic(endpoint, robots)
        clients = (
            [
                PageClient(f"http://127.0.0.1:{http_port}/", 30),
                PageClient(f"http://127.0.0.1:{http_port}/", 600),
            ]
            if page
            else []
        )
        proc = psutil.Process(view.pid)
        traffic.start()
        browser = browser_or_none(f"http://127.0.0.1:{http_port}/") if page else None
        time.sleep(min(5.0, duration / 4))  # warm-up: buffers filling, imports done
        cpu0, sent0, t0 = sum(proc.cpu_times()[:2]), traffic.sent, time.monotonic()
        rss = {}
        marks = {
            "60s": min(60.0, duration / 4),
            "120s": min(120.0, duration / 2),
            "300s": min(300.0, duration * 0.75),
        }
        trace = []  # (s, the page's heap MB) every 30 s
        while time.monotonic() - t0 < duration:
            time.sleep(1.0)
            elapsed = time.monotonic() - t0
            if browser is not None and elapsed >= 30 * (len(trace) + 1):
                trace.append((round(elapsed), round(browser.heap_mb(), 3)))
            for name, at in marks.items():
                if f"rss_{name}_mb" not in rss and elapsed >= at:
                    rss[f"rss_{name}_mb"] = proc.memory_info().rss / 1e6
                    if browser is not None:
                        rss[f"page_heap_{name}_mb"] = browser.heap_mb()
                        rss[f"page_dom_{name}"] = browser.dom_nodes()
        cpu1, sent1, t1 = sum(proc.cpu_times()[:2]), traffic.sent, time.monotonic()
        rss["rss_end_mb"] = proc.memory_info().rss / 1e6
        if browser is not None:
            rss["page_heap_end_mb"] = browser.heap_mb()
            rss["page_dom_end"] = browser.dom_nodes()
            rss["page_path_points"] = browser.path_points()
            rss["page_heap_growth_percent"] = (
                rss["page_heap_end_mb"] / rss["page_heap_120s_mb"] - 1
            ) * 100
            after = [mb for at, mb in trace if at > marks["120s"]]
            rss["page_heap_max_after_120s_mb"] = max(after, default=None)
            rss["page_heap_trace"] = trace
            browser.close()
        bytes_s = sum(c.bytes for c in clients) / (t1 - t0) / max(len(clients), 1)
        for c in clients:
            c.stop.set()
        traffic.close()
    finally:
        view.terminate()
        try:
            view.wait(15)
        except subprocess.TimeoutExpired:
            view.kill()
            view.wait()
    odoms = sent1 - sent0
    return {
        "page": page,
        "robots": robots,
        "seconds": round(t1 - t0, 1),
        "odom_msgs": odoms,
        "cpu_s": cpu1 - cpu0,
        "cpu_us_per_odom": (cpu1 - cpu0) * 1e6 / odoms,
        "cpu_percent": (cpu1 - cpu0) / (t1 - t0) * 100,
        "stream_kB_s": bytes_s / 1e3 if page else None,
        **rss,
        # from 300 s on every bound is reached (the rings are written at the start; the path
        # reaches its 20,000 points at 200 s at 0.2 m/s): growth after that would be a leak
        "rss_growth_percent": (rss["rss_end_mb"] / rss["rss_300s_mb"] - 1) * 100,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="the long run, s (default 600)")
    ap.add_argument("--robots", type=int, default=4, help="robots of the long run (default 4)")
    ap.add_argument("--short", type=float, default=60.0, help="the other runs, s (default 60)")
    args = ap.parse_args(argv)
    rows = []
    with Cluster() as c:
        rows.append(run_view(c.endpoint, args.robots, args.short, page=False))  # baseline
        rows.append(run_view(c.endpoint, 1, args.short, page=True))
        rows.append(run_view(c.endpoint, args.robots, args.duration, page=True))
    base = rows[0]["cpu_us_per_odom"]
    for r in rows:
        r["cpu / baseline"] = r["cpu_us_per_odom"] / base
    page_cost = (rows[2]["cpu_s"] / rows[2]["seconds"] - rows[0]["cpu_s"] / rows[0]["seconds"]) / (
        args.robots * RATE_HZ
    )
    print(
        table(
            rows,
            [
                "page",
                "robots",
                "seconds",
                "odom_msgs",
                "cpu_us_per_odom",
                "cpu / baseline",
                "cpu_percent",
                "stream_kB_s",
                "rss_60s_mb",
                "rss_300s_mb",
                "rss_end_mb",
                "rss_growth_percent",
                "page_heap_60s_mb",
                "page_heap_120s_mb",
                "page_heap_300s_mb",
                "page_heap_end_mb",
                "page_heap_growth_percent",
                "page_heap_max_after_120s_mb",
                "page_dom_120s",
                "page_dom_end",
                "page_path_points",
            ],
        )
    )
    print(
        f"the page's own cost: {page_cost * 1e6:.0f} CPU-us per odom (with its tf and "
        f"joint_states), {page_cost * RATE_HZ * 100:.2f} % of a core per robot at 100 Hz"
    )
    print(f"written to {save('web', {'rows': rows, 'page_us_per_odom': page_cost * 1e6})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The viewer: replay.html is self-contained and renders offline; --meshcat serves live.

The offline checks open the replay in real headless Chromium (Debian's ``chromium``;
.ci/run installs it) inside ``unshare -n``, a network namespace without interfaces, and
read Chromium's net log for any request that is not local.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import xml.etree.ElementTree as ET
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from sewb_drake.app.cli import main
from sewb_drake.app.visualization import (
    VisualizationConfig,
    make_meshcat,
    panda_mesh_dir,
    viewer_urdf,
)
from sewb_drake.scene.scenario import RobotConfig

ROOT = Path(__file__).resolve().parent.parent
STALL = ROOT / "diagrams" / "static_stall.yaml"
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--disable-extensions",
                  "--disable-features=NetworkTimeServiceQuerying", "--window-size=800,600",
                  "--disable-dev-shm-usage"]
LOCAL_SCHEMES = ("file:", "data:", "blob:", "chrome")
# A remote script or stylesheet: <script src="http...">, <link href="//...">.
REMOTE_SOURCE = re.compile(
    r"<(?:script|link)\b[^>]*\b(?:src|href)\s*=\s*[\"']?\s*(?:https?:)?//", re.IGNORECASE)


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> Path:
    """replay.html of a 1 s run of the stall scene (replay is on by default)."""
    out = tmp_path_factory.mktemp("viz") / "run"
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        assert main(["run", "diagrams/static_stall.yaml", "--duration", "1.0",
                     "--out", str(out)]) == 0
    finally:  # main() replaces the root logger's handlers: undo it
        for h in root.handlers:
            if h not in handlers:
                h.close()
        root.handlers[:] = handlers
        root.setLevel(level)
    return out / "replay.html"


def test_replay_is_written_and_self_contained(replay):
    assert replay.exists()
    assert replay.stat().st_size > 1_000_000  # the viewer's scripts (and meshes) inlined
    html = replay.read_text(encoding="utf-8")
    remote = REMOTE_SOURCE.findall(html)
    assert not remote, f"remote script/stylesheet sources in replay.html: {remote[:3]}"


def _require_offline_chromium() -> None:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} not installed (CI installs Debian's chromium)")
    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) not found: cannot cut the network off")
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"unshare -n failed (needs root): {probe.stderr.strip()}")


def _render_offline(url: str, work: Path, cap_ms: int = 60000) -> tuple[Path, Path]:
    """Screenshot and net log of ``url`` in headless Chromium without any network.

    Chromium takes the screenshot once the page has loaded, or after ``cap_ms`` if it has
    not (``--timeout``). Not with ``--virtual-time-budget``: with it Chromium 156 hung on
    the replay (WebGL drawn, then no screenshot) in 3 of 6 tries here, and in all three of
    a CI run's attempts; without it, 11 of 11 screenshots came in 8-25 s, the scene drawn
    in each, both cores busy or not."""
    work.mkdir(parents=True, exist_ok=True)
    png, netlog = work / "shot.png", work / "netlog.json"
    errors = []
    for attempt in range(3):  # headless Chromium now and then hangs at start-up: retry
        profile = work / f"profile{attempt}"
        cmd = ["unshare", "-n", str(CHROMIUM), *CHROMIUM_FLAGS,
               f"--user-data-dir={profile}", f"--timeout={cap_ms}",
               f"--screenshot={png}", f"--log-net-log={netlog}", url]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)
        try:
            _, stderr = proc.communicate(timeout=cap_ms / 1000 + 60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # chromium's children too
            proc.communicate()
            errors.append(f"attempt {attempt}: timed out after {cap_ms / 1000 + 60:g} s")
            continue
        if png.exists():
            return png, netlog
        errors.append(f"attempt {attempt}: exit {proc.returncode}: {stderr[-1000:]}")
    raise AssertionError("no screenshot: " + " | ".join(errors))


def _page_requests(netlog: Path) -> list[str]:
    """Non-local URLs in the net log, less Chromium's own requests (initiator 'not an
    origin': its updater pings, which ignore --disable-component-update)."""
    log = json.loads(netlog.read_text())
    names = {v: k for k, v in log["constants"]["logEventTypes"].items()}
    urls: set[str] = set()
    browser: set[str] = set()

    def walk(x):
        if isinstance(x, dict):
            for k, v in x.items():
                if k == "url" and isinstance(v, str):
                    urls.add(v)
                else:
                    walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    for event in log["events"]:
        params = event.get("params", {})
        walk(params)
        if (names.get(event["type"]) == "URL_REQUEST_START_JOB"
                and params.get("initiator") == "not an origin"):
            browser.add(params.get("url", ""))
    return sorted(u for u in urls - browser if not u.startswith(LOCAL_SCHEMES))


def test_the_net_log_check_sees_a_remote_script(tmp_path):
    """The control: a page with a remote script is caught by the net log check."""
    _require_offline_chromium()
    page = tmp_path / "remote.html"
    page.write_text('<html><head><script src="http://example.com/x.js"></script></head>'
                    '<body>x</body></html>')
    _, netlog = _render_offline(page.as_uri(), tmp_path / "chromium")
    assert "http://example.com/x.js" in _page_requests(netlog)


def test_replay_renders_offline_in_chromium(replay, tmp_path):
    _require_offline_chromium()
    png, netlog = _render_offline(replay.as_uri(), tmp_path / "chromium")
    image = matplotlib.image.imread(png)[..., :3]
    pixels = np.round(image.reshape(-1, 3) * 255).astype(np.uint8)
    colours, counts = np.unique(pixels, axis=0, return_counts=True)
    assert image.std() > 0.02, "the screenshot is blank"
    assert 1 - counts.max() / len(pixels) > 0.01, f"one colour {colours[counts.argmax()]}"
    remote = _page_requests(netlog)
    assert not remote, f"the replay asked the network for {remote[:5]}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _sewb() -> list[str]:
    script = Path(sys.executable).parent / "sewb"
    return [str(script)] if script.exists() else [sys.executable, "-m", "sewb_drake.app.cli"]


def test_meshcat_serves_the_run_live(tmp_path):
    port = _free_port()
    out = tmp_path / "live"
    cmd = [*_sewb(), "run", str(STALL), "--meshcat", "--port", str(port), "--duration", "2",
           "--realtime-rate", "1.0", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        status, body = None, ""
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://localhost:{port}/", timeout=2) as r:
                    status, body = r.status, r.read().decode("utf-8", "replace")
                break
            except OSError:
                time.sleep(0.2)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert status == 200, f"no page on port {port} while running; stderr: {stderr[-2000:]}"
    assert "<title>Drake MeshCat</title>" in body
    assert proc.returncode == 0, stderr[-2000:]
    assert f"http://localhost:{port}" in stderr  # the URL is printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["realtime_factor"] < 1.2  # paced at real time
    assert (out / "replay.html").exists()


def test_meshcat_listens_on_loopback_only():
    tcp = Path("/proc/net/tcp")
    if not tcp.exists():
        pytest.skip("no /proc/net/tcp to read the listening sockets from")
    meshcat = make_meshcat(VisualizationConfig())
    port = meshcat.port()
    listening = []  # local addresses (hex IP:port) of the sockets in state LISTEN (0A)
    for table in (tcp, Path("/proc/net/tcp6")):
        if table.exists():
            listening += [line.split()[1] for line in table.read_text().splitlines()[1:]
                          if line.split()[3] == "0A"]
    mine = {a.split(":")[0] for a in listening if int(a.split(":")[1], 16) == port}
    loopback = {"0100007F", "00000000000000000000000001000000"}  # 127.0.0.1, ::1
    assert mine and mine <= loopback, mine


def test_bad_realtime_rate_is_one_line(tmp_path, capsys):
    root = logging.getLogger()
    handlers = list(root.handlers)
    try:
        code = main(["run", str(STALL), "--realtime-rate", "-1", "--out", str(tmp_path / "r")])
    finally:
        root.handlers[:] = handlers
    assert code == 2
    assert "realtime_rate = -1.0: expected >= 0" in capsys.readouterr().err


def test_realtime_rate_defaults():
    assert VisualizationConfig().target_realtime_rate() == 0.0
    assert VisualizationConfig(meshcat=True).target_realtime_rate() == 1.0
    assert VisualizationConfig(meshcat=True, realtime_rate=0.5).target_realtime_rate() == 0.5
    assert not VisualizationConfig(replay=False).enabled


@pytest.mark.parametrize("meshes", [True, False])
def test_viewer_urdf_has_visuals_only(meshes):
    mesh_dir = panda_mesh_dir() if meshes else None
    if meshes and mesh_dir is None:
        pytest.skip("example-robot-data not installed")
    urdf = (ROOT / RobotConfig().model).read_text()
    text = viewer_urdf(urdf, mesh_dir)
    root = ET.fromstring(text)
    assert not list(root.iter("collision"))
    links = {link.get("name"): link for link in root.iter("link")}
    assert not links["base_link"].findall("visual")  # the truth scene draws the base
    for name in [f"panda_link{i}" for i in range(8)] + ["panda_hand"]:
        assert links[name].findall("visual"), name
    meshes_used = [m.get("filename") for m in root.iter("mesh")]
    assert (len(meshes_used) == 11) if meshes else not meshes_used  # 8 links, hand, fingers
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromString(text, "urdf")
    plant.Finalize()
    assert plant.num_positions() == 10

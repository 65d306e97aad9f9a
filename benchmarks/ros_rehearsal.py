"""The ROS 1 and ROS 2 stations rehearsed against the fake robot, one after the other.

    .venv/bin/python benchmarks/ros_rehearsal.py [--duration 30] [--rate-hz 100] [--out DIR]

Each: the fake robot (``sewb-fake-robot``, ``--ros2`` for ROS 2) as its own process and
``sewb run diagrams/exp1_dynamic.yaml --hardware`` against it. ROS 1 with a rosmaster on a
free loopback port (Debian's ROS 1 packages, from .venv); ROS 2 from .venv-ros2 inside a
private network namespace (``unshare -n``, loopback up,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; root). Prints per station: targets, the fake
robot's true minimum distance, the command interval at the robot (p50, p99, max), the
command latency from leaving the controller to the robot applying it (p50, p99; ROS 2's
TwistStamped carries its send time, ROS 1's Twist none), the watchdog trips and the tick
(p50, p99), with the host. Writes ``rehearsal.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _figures(run: Path, record: Path) -> dict:
    metrics = json.loads((run / "metrics.json").read_text())
    with np.load(record) as r:
        t, latency = r["twist_t"], r["command_latency_s"]
        true_min = float(r["true_min_distance_m"])
    sent = metrics["driver"]["commands_sent"]
    gaps = np.diff(t[:sent]) * 1e3 if len(t) > 1 else np.zeros(1)
    out = {"targets": f"{metrics['targets_reached']}/{metrics['targets_total']}",
           "true_min_distance_m": true_min,
           "commands_sent": sent, "commands_received": int(len(t)),
           "interval_ms": {k: float(np.percentile(gaps, q)) for k, q in
                           (("p50", 50), ("p99", 99), ("max", 100))},
           "watchdog_trips": metrics["driver"]["watchdog_trips"],
           "tick_us": {k: metrics["tick_time_us"][k] for k in ("p50", "p99")}}
    if len(latency):
        out["latency_ms"] = {k: float(np.percentile(latency, q) * 1e3)
                             for k, q in (("p50", 50), ("p99", 99))}
    return out


def _rehearse(python: Path, sewb: Path, driver: str, out: Path, duration: float, rate: float,
              env: dict, wrap) -> dict:
    overrides = f"{{driver: {driver}, controller: {{rate_hz: {rate}}}}}"
    record, run = out / "fake_robot.npz", out / "run"
    # the fake robot stops by itself a while after the run (it writes its record then)
    fake = [str(python), "-m", "sewb_drake.drivers.fake_robot", str(EXP1), "--set", overrides,
            "--record", str(record), "--duration", str(duration + 20)] + (
                ["--ros2"] if "Ros2" in driver else [])
    cmd = [str(sewb), "run", str(EXP1), "--set", overrides, "--hardware", "--duration",
           str(duration), "--out", str(run)]
    script = (f"{' '.join(map(shlex.quote, fake))} > {out / 'fake.log'} 2>&1 & fake=$!; "
              f"sleep 3; {' '.join(map(shlex.quote, cmd))} > {out / 'run.out'} 2>&1; "
              "wait $fake")
    subprocess.run(wrap(script), cwd=ROOT, env=env, check=True, timeout=duration + 300)
    return _figures(run, record)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="each run [s]")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="controller.rate_hz")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from sewb_drake.app import host

    out = args.out or Path(tempfile.mkdtemp(prefix="rehearsal-"))
    results = {"host": host.describe(), "duration_s": args.duration, "rate_hz": args.rate_hz}
    base_env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_")}

    venv = ROOT / ".venv" / "bin"
    port = _free_port()
    env1 = dict(base_env, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
                ROS_HOSTNAME="127.0.0.1", ROS_LOG_DIR=str(out / "ros_log"))
    master = subprocess.Popen([shutil.which("rosmaster") or "rosmaster", "--core", "-p",
                               str(port)], env=env1, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    try:
        time.sleep(2.0)
        (out / "ros1").mkdir(parents=True, exist_ok=True)
        results["ros1"] = _rehearse(venv / "python", venv / "sewb", "!RosDriver {}",
                                    out / "ros1", args.duration, args.rate_hz, env1,
                                    lambda s: ["bash", "-c", s])
    finally:
        master.terminate()
        master.wait(timeout=30)

    venv2 = ROOT / ".venv-ros2" / "bin"
    env2 = {k: v for k, v in base_env.items()
            if k not in ("PYTHONPATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH")}
    env2.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=str(out / "ros2_log"))
    (out / "ros2").mkdir(parents=True, exist_ok=True)
    results["ros2"] = _rehearse(venv2 / "python", venv2 / "sewb", "!Ros2Driver {}",
                                out / "ros2", args.duration, args.rate_hz, env2,
                                lambda s: ["unshare", "-n", "bash", "-c",
                                           f"ip link set lo up && {s}"])
    (out / "rehearsal.json").write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))
    print(f"-> {out / 'rehearsal.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

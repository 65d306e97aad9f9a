"""What the ROS 1 and the ROS 2 station tests share: a polling wait and the fake robot as
a separate process. Imports no ROS (the ROS 2 checks run it in .venv-ros2)."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
EXP1 = ROOT / "diagrams" / "exp1_dynamic.yaml"


def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.01):
    """Polls until ``condition()`` is truthy (its value), or fails naming ``what``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class FakeRobotProcess:
    """``python -m sewb_drake.drivers.fake_robot`` (``extra``: e.g. ``--ros2``) with the
    test's scenario overrides, recording into the test's folder."""

    def __init__(self, tmp_path: Path, overrides: str, extra: tuple = ()):
        self.record_path = tmp_path / "fake_robot.npz"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sewb_drake.drivers.fake_robot", str(EXP1), *extra,
             "--set", overrides, "--record", str(self.record_path)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            text=True, cwd=ROOT)
        line = self.proc.stdout.readline()  # blocks until ready (or the process dies)
        assert "fake_robot: ready" in line, line + self.proc.stdout.read()

    def finish(self) -> dict:
        """Stops the node (SIGINT) and returns its record."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=120)
        assert self.proc.returncode == 0, out
        with np.load(self.record_path) as r:
            return {k: r[k] for k in r.files}

    def kill(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(timeout=30)

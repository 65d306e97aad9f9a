"""The host that wall times were measured on: what it is, and how fast it runs a fixed
reference workload.

A tick's wall time says as much about the CPU as about the code: the same commit ticks
about 4.5 times slower on one machine of this project's kind than on another
(docs/speed.md).
``describe()`` names the host in every run's ``metrics.json``; ``reference_us()`` times
the kind of work a tick is made of, so that a tick measured on one host can be read
against a tick measured on another, as a multiple of the reference measured with it.
"""

from __future__ import annotations

import functools
import os
import platform
import statistics
import sys
import time
from importlib import metadata

import numba
import numpy as np

_PACKAGES = ("drake", "numpy", "numba")


def describe() -> dict:
    """The CPU (model, family and model numbers, MHz, logical CPUs), Python (version, the
    interpreter's executable, and the shared libpython it runs from, None when it is built
    into the executable) and the versions of the packages the tick's speed depends on:
    read once per process (a bench's runs share it), a fresh copy each call.

    The interpreter is named by its executable and libpython rather than by a build flag:
    ``sysconfig`` does not show Debian's PGO and LTO, and the build moves the tick
    (docs/speed.md)."""
    machine = _describe()
    return {**machine, "packages": dict(machine["packages"])}


@functools.cache
def _describe() -> dict:
    cpu = _cpuinfo()
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "cpu": cpu.get("model name", platform.processor() or platform.machine()),
        "cpu_family": cpu.get("cpu family"), "cpu_model": cpu.get("model"),
        "cpu_mhz": float(cpu["cpu MHz"]) if "cpu MHz" in cpu else None,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "python_executable": os.path.realpath(sys.executable),
        "python_libpython": _shared_libpython(),
        "packages": versions,
    }


def _shared_libpython() -> str | None:
    """The path of the shared libpython this process runs from (from /proc/self/maps),
    None when the interpreter has it built in (or the maps cannot be read)."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as f:
            for line in f:
                fields = line.split(maxsplit=5)  # address, perms, offset, dev, inode, path
                path = fields[5].strip() if len(fields) == 6 else ""
                if os.path.basename(path).startswith("libpython"):
                    return path
    except OSError:
        pass
    return None


def _cpuinfo() -> dict:
    """The first processor's fields of /proc/cpuinfo (empty where there is none)."""
    fields = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if not line.strip():
                    break  # the end of the first processor's block
                key, _, value = line.partition(":")
                fields[key.strip()] = value.strip()
    except OSError:
        pass
    return fields


@numba.njit(cache=True)
def _kernel(A, x, y, lower, margin, index, counts, out):
    """y = A x, the rows' margins against ``lower``, a count per index: a compiled call
    with eight array arguments, as a tick makes a dozen of. Like the policy's checks, but
    its own on purpose: the reference must not change when the tick's code does."""
    for i in range(A.shape[0]):
        total = 0.0
        for j in range(A.shape[1]):
            total += A[i, j] * x[j]
        y[i] = total
        margin[i] = total - lower[i]
    counts[:] = 0
    for i in range(margin.shape[0]):
        if margin[i] <= 0.0:
            counts[index[i]] += 1
    out[0] = margin.min()
    return out[0]


class _Reference:
    """One unit of the reference workload's state (made once, outside the timing)."""

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        self.A = rng.standard_normal((9, 9))
        self.x = rng.standard_normal(9)
        self.y = np.zeros(9)
        self.lower = rng.standard_normal(9)
        self.margin = np.zeros(9)
        self.index = np.arange(9, dtype=np.int64) % 3
        self.counts = np.zeros(3, np.int64)
        self.out = np.zeros(1)
        self.parts = [self.x[:3], self.x[3:6], self.x[6:]]
        self.stacked = np.zeros(9)

    def unit(self) -> float:
        """A compiled call, three numpy calls on 9-vectors and a few Python calls."""
        _kernel(self.A, self.x, self.y, self.lower, self.margin, self.index, self.counts,
                self.out)
        v = self.A @ self.x
        np.concatenate(self.parts, out=self.stacked)
        total = float(v.dot(self.stacked))
        for k in range(5):
            total += _python_step(k, total)
        return total


def _python_step(k: int, total: float) -> float:
    return 0.0 if total != total else 1e-9 * k


def reference_us(units: int = 2000, repeats: int = 7) -> float:
    """The median wall time of one unit of the reference workload [us], over ``repeats``
    rounds of ``units`` units (the first call, which compiles, is not timed)."""
    if units < 1 or repeats < 1:
        raise ValueError(f"reference_us: units = {units}, repeats = {repeats}: expected >= 1")
    ref = _Reference()
    ref.unit()
    rounds = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        for _ in range(units):
            ref.unit()
        rounds.append((time.perf_counter_ns() - start) / units / 1e3)
    return statistics.median(rounds)

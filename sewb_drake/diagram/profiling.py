"""Wall-time profile of controller ticks: per-part laps and totals, summarized as p50/p99."""

from __future__ import annotations

import time

import numpy as np

# SEWB's own laps, then the systems that run their own update at the same instant
OWN_PARTS = ("kinematics", "distances", "gradients", "nominal", "primary_qp", "glue")
OTHER_PARTS = ("task", "predictor")  # the task sequencer's and the predictor's updates
PARTS = OWN_PARTS + OTHER_PARTS
_now = time.perf_counter_ns  # the clock of the laps [ns]


class TickProfiler:
    """Collects one record per control tick.

    The SEWB system calls ``begin(t)``, ``lap(part)`` after each part and ``end()``; the
    task sequencer and the predictor, which have their own update events, report them with
    ``add(part, t, ns)`` (``add_predictor``/``add_task``), and a tick's total includes the
    updates that ran at the same instant. (The sequencer runs first and evaluates the
    kinematics, which the SEWB tick then reads from the evaluator's cache: its lap is the
    first evaluation's cost.)
    """

    def __init__(self) -> None:
        self.times: list[float] = []
        self.laps: dict[str, list[int]] = {p: [] for p in PARTS}
        self._other: dict[str, dict[float, int]] = {p: {} for p in OTHER_PARTS}
        self._marks: list[tuple[str, int]] = []  # this tick's (part, time of its lap end)

    def begin(self, t: float) -> None:
        self._marks = [("", _now())]
        self.times.append(t)

    def lap(self, part: str) -> None:
        """The time since the last lap (or ``begin``) is ``part``'s (added to it, when a
        part laps twice). Only a mark here; ``end`` sums them (the profiler's own cost in
        the tick stays small)."""
        self._marks.append((part, _now()))

    def end(self) -> None:
        self.lap("glue")
        current = dict.fromkeys(OWN_PARTS, 0)
        marks = self._marks
        for (_, before), (part, now) in zip(marks[:-1], marks[1:], strict=True):
            current[part] += now - before
        for part in OWN_PARTS:
            self.laps[part].append(current[part])

    def add(self, part: str, t: float, ns: int) -> None:
        """The wall time ``ns`` of an update of ``part`` (one of OTHER_PARTS) at time t."""
        self._other[part][round(t, 9)] = ns

    def add_predictor(self, t: float, ns: int) -> None:
        self.add("predictor", t, ns)

    def add_task(self, t: float, ns: int) -> None:
        self.add("task", t, ns)

    def totals_ns(self) -> np.ndarray:
        """Per tick: SEWB's parts plus the other systems' updates of the same instant [ns]."""
        if not self.times:
            return np.zeros(0)
        for part in OTHER_PARTS:
            other = self._other[part]
            self.laps[part] = [other.get(round(t, 9), 0) for t in self.times]
        return np.sum([self.laps[p] for p in PARTS], axis=0)

    def summary_us(self) -> dict[str, dict[str, float]]:
        """p50/p99/mean per part and for the whole tick [us]."""
        total = self.totals_ns()
        out = {}
        for name, values in [("tick", total)] + [(p, np.asarray(self.laps[p])) for p in PARTS]:
            v = np.asarray(values, float) / 1e3
            if len(v) == 0:
                v = np.zeros(1)
            out[name] = {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                         "mean": float(v.mean()), "max": float(v.max())}
        return out

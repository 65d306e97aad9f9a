"""Wall-time profile of controller ticks: per-part laps and totals, summarized as p50/p99."""

from __future__ import annotations

import time

import numpy as np

from sewb_drake.diagram.spool import Spool

# SEWB's own laps, then the systems that run their own update at the same instant
OWN_PARTS = ("kinematics", "distances", "gradients", "nominal", "primary_qp", "glue")
# the task sequencer's, the predictor's and the route's updates
OTHER_PARTS = ("task", "predictor", "route")
PARTS = OWN_PARTS + OTHER_PARTS
_now = time.perf_counter_ns  # the clock of the laps [ns]


class TickProfiler:
    """Collects one record per control tick, in fixed memory (diagram/spool.py: a run of an
    hour keeps one block of records in memory, the rest in a temporary file).

    The SEWB system calls ``begin(t)``, ``lap(part)`` after each part and ``end()``; the
    task sequencer, the predictor and the route, which have their own update events, report
    them with ``add(part, t, ns)`` (``add_predictor``/``add_task``), and a tick's total
    includes the
    updates that ran at the same instant. (The sequencer runs first and evaluates the
    kinematics, which the SEWB tick then reads from the evaluator's cache: its lap is the
    first evaluation's cost.)
    """

    def __init__(self) -> None:
        self._ticks = Spool(1 + len(OWN_PARTS))  # (t [s], each own part's ns)
        self._others = {p: Spool(2) for p in OTHER_PARTS}  # (t [s], ns) per update
        self._column = {p: 1 + i for i, p in enumerate(OWN_PARTS)}
        self._row = [0.0] * (1 + len(OWN_PARTS))
        self._marks: list[tuple[str, int]] = []  # this tick's (part, time of its lap end)

    def begin(self, t: float) -> None:
        self._marks = [("", _now())]
        self._row[0] = t

    def lap(self, part: str) -> None:
        """The time since the last lap (or ``begin``) is ``part``'s (added to it, when a
        part laps twice). Only a mark here; ``end`` sums them (the profiler's own cost in
        the tick stays small)."""
        self._marks.append((part, _now()))

    def end(self) -> None:
        self.lap("glue")
        row, column = self._row, self._column
        for i in range(1, len(row)):
            row[i] = 0
        marks = self._marks
        for (_, before), (part, now) in zip(marks[:-1], marks[1:], strict=True):
            row[column[part]] += now - before
        self._ticks.append(row)

    def add(self, part: str, t: float, ns: int) -> None:
        """The wall time ``ns`` of an update of ``part`` (one of OTHER_PARTS) at time t."""
        self._others[part].append((t, ns))

    def add_predictor(self, t: float, ns: int) -> None:
        self.add("predictor", t, ns)

    def add_task(self, t: float, ns: int) -> None:
        self.add("task", t, ns)

    def __len__(self) -> int:
        """The ticks recorded."""
        return len(self._ticks)

    @property
    def times(self) -> np.ndarray:
        """Each tick's time [s]."""
        return self._ticks.array()[:, 0]

    @property
    def laps(self) -> dict[str, np.ndarray]:
        """Per part, its ns at each tick (the other systems' at the same instant, 0 where
        none ran)."""
        ticks = self._ticks.array()
        out = {p: ticks[:, self._column[p]].astype(np.int64) for p in OWN_PARTS}
        for part in OTHER_PARTS:
            out[part] = _at_ticks(ticks[:, 0], self._others[part].array())
        return out

    def totals_ns(self) -> np.ndarray:
        """Per tick: SEWB's parts plus the other systems' updates of the same instant [ns]."""
        return _totals(self.laps)

    def summary_us(self) -> dict[str, dict[str, float]]:
        """p50/p99/mean per part and for the whole tick [us]."""
        laps = self.laps  # the records read back once, for the parts and their totals
        total = _totals(laps)
        out = {}
        for name, values in [("tick", total)] + [(p, laps[p]) for p in PARTS]:
            v = np.asarray(values, float) / 1e3
            if len(v) == 0:
                v = np.zeros(1)
            out[name] = {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                         "mean": float(v.mean()), "max": float(v.max())}
        return out


def _totals(laps: dict[str, np.ndarray]) -> np.ndarray:
    """Per tick, the sum of every part's laps [ns] (empty without ticks)."""
    return np.sum([laps[p] for p in PARTS], axis=0) if len(laps[PARTS[0]]) else np.zeros(0)


def _at_ticks(tick_times: np.ndarray, updates: np.ndarray) -> np.ndarray:
    """The ns of each update (rows (t, ns)) at the tick of the same instant (to 1 ns; the
    last of several), 0 at the ticks without one; updates at no tick's instant are left
    out."""
    out = np.zeros(len(tick_times), np.int64)
    if not len(updates) or not len(tick_times):
        return out
    keys = np.round(tick_times * 1e9).astype(np.int64)
    theirs = np.round(updates[:, 0] * 1e9).astype(np.int64)
    at = np.minimum(np.searchsorted(keys, theirs), len(keys) - 1)
    hit = keys[at] == theirs
    out[at[hit]] = updates[hit, 1].astype(np.int64)
    return out

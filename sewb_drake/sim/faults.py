"""The sim station's sensor faults (scene/faults.py's ``Faults``), applied to the motion
capture's samples: outliers, a frozen stream and swapped markers. (The extra latencies
lengthen the sensors' own delays, station.py; the solver failures are the policy's.)

Every random number comes from the run's seed and the sample's index, apart from the
noise's and the dropout's, so a run with a fault sees the same noise as the run without.
"""

from __future__ import annotations

import numpy as np

from sewb_drake.scene.faults import Faults


def fault_windows(rate_hz: float, length_s: float, until_s: float,
                  rng: np.random.Generator) -> np.ndarray:
    """The start times [s] of windows of ``length_s`` in [0, until_s): a Poisson process of
    rate ``rate_hz`` restarted at the end of each window (so none overlap). Empty for a
    rate of 0."""
    starts = []
    t = 0.0
    if rate_hz > 0:
        while True:
            t += rng.exponential(1.0 / rate_hz)
            if t >= until_s:
                break
            starts.append(t)
            t += length_s
    return np.asarray(starts, float)


class SensorFaults:
    """The motion capture's faults of one run; ``apply`` changes sample k in place."""

    def __init__(self, faults: Faults, swap: tuple[int, int] | None, seed: int,
                 until_s: float):
        self._outlier_rate = float(faults.outlier_rate)
        self._jump = float(faults.outlier_jump_m)
        rng = np.random.default_rng([seed, 31])
        self._freezes = fault_windows(faults.freeze_rate_hz, faults.freeze_s, until_s, rng)
        self._freeze_s = float(faults.freeze_s)
        self._swaps = fault_windows(faults.swap_rate_hz, faults.swap_s, until_s, rng)
        self._swap_s = float(faults.swap_s)
        self._pair = swap
        self._seed = seed
        self.outliers = 0  # measurements made outliers
        self.frozen = 0  # samples not taken (the stream repeated the last one)
        self.swapped = 0  # samples with the pair's markers swapped

    @property
    def any(self) -> bool:
        return bool(self._outlier_rate > 0 or len(self._freezes) or len(self._swaps))

    @staticmethod
    def _inside(starts: np.ndarray, length: float, t: float) -> bool:
        i = int(np.searchsorted(starts, t, side="right")) - 1
        return i >= 0 and t < starts[i] + length

    def frozen_at(self, t: float) -> bool:
        """Whether the stream is frozen at the sample time t [s]: no new sample."""
        if len(self._freezes) and self._inside(self._freezes, self._freeze_s, t):
            self.frozen += 1
            return True
        return False

    def apply(self, p: np.ndarray, k: int, t: float) -> None:
        """Sample k (taken at t [s]; positions (n, 3), NaN rows unseen) with its faults."""
        if self._outlier_rate > 0:
            rng = np.random.default_rng([self._seed, k, 2])
            hit = (rng.random(len(p)) < self._outlier_rate) & np.isfinite(p[:, 0])
            if hit.any():
                direction = rng.normal(size=(int(hit.sum()), 3))
                direction /= np.linalg.norm(direction, axis=1, keepdims=True)
                p[hit] += self._jump * direction
                self.outliers += int(hit.sum())
        if (self._pair is not None and len(self._swaps)
                and self._inside(self._swaps, self._swap_s, t)):
            i, j = self._pair
            p[[i, j]] = p[[j, i]]
            self.swapped += 1

    def counts(self) -> dict[str, int]:
        return {"outliers": self.outliers, "frozen_samples": self.frozen,
                "swapped_samples": self.swapped}

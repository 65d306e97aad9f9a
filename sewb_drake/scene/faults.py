"""Injected faults: what goes wrong on a real station, as a scenario's ``faults:`` section.

Every fault here is unknown to the controller: it plans with the station's drives and
sensors as they should be (``driver.drives``) and meets these on top. Measurement noise and
dropout, which the filter is tuned for, stay the driver's (``driver.measurement_noise_m``,
``driver.measurement_dropout``). The sim station injects the sensor faults
(sewb_drake/sim/faults.py); the solver failures are injected into SEWB's QP on any station.
A run folder's scenario.yaml holds them, so a rerun of it replays them (their random
numbers come from the scenario's seed).

``sewb faults`` runs a matrix of them (:data:`FAULT_MATRIX`), docs/faults.md.
"""


import dataclasses as dc
import math
import typing


@dc.dataclass
class Faults:
    """The faults of a run; the defaults are none.

    Windows (a frozen stream, swapped markers) start at random times, a Poisson process of
    the given rate counted from the end of the window before, so they never overlap; their
    times come from the scenario's seed.
    """

    # the obstacles' measurements arrive this much later than the controller plans for
    # (on top of driver.drives.mocap_latency_s), plus up to mocap_jitter_s (uniform) [s]
    mocap_latency_s: float = 0.0
    mocap_jitter_s: float = 0.0  # [s]
    # each measurement of a sphere jumps by outlier_jump_m in a random direction with this
    # probability (a marker mislabelled for one frame)
    outlier_rate: float = 0.0
    outlier_jump_m: float = 0.5  # [m]
    # the obstacle stream freezes at this rate: for freeze_s, every measurement repeats the
    # last one taken before the window (a tracker that stops and republishes) [1/s]
    freeze_rate_hz: float = 0.0
    freeze_s: float = 0.5  # [s]
    # the markers of two obstacles (swap_pair, by name; empty: the first two of
    # ``obstacles``) are swapped at this rate, for swap_s each time [1/s]
    swap_rate_hz: float = 0.0
    swap_s: float = 0.2  # [s]
    swap_pair: list[str] = dc.field(default_factory=list)
    # the robot's measured state (odometry and joints) arrives this much later than the
    # controller plans for (on top of driver.drives' state latencies) [s]
    state_latency_s: float = 0.0
    # the probability that a control tick's QP solver fails (every attempt of that tick:
    # the full QP and the cascade's), so that the soft brake takes the tick; SEWB's QP only
    solver_failure_rate: float = 0.0

    def any_sensor_fault(self) -> bool:
        """Whether a fault the sim station injects is on (all but the solver's)."""
        return bool(self.mocap_latency_s or self.mocap_jitter_s or self.outlier_rate
                    or self.freeze_rate_hz or self.swap_rate_hz or self.state_latency_s)

    def names(self) -> list[str]:
        """The fields that differ from the defaults (what this run injects)."""
        none = Faults()
        return [f.name for f in dc.fields(self) if getattr(self, f.name) != getattr(none, f.name)]


# (field, upper bound or None, what the value must be) for the checks below
_SECONDS = "a finite number >= 0 [s]"
_FIELDS: tuple[tuple[str, float | None, str], ...] = (
    ("mocap_latency_s", None, _SECONDS),
    ("mocap_jitter_s", None, _SECONDS),
    ("outlier_rate", 1.0, "a probability in [0, 1]"),
    ("outlier_jump_m", None, "a finite number >= 0 [m]"),
    ("freeze_rate_hz", None, "a finite number >= 0 [1/s]"),
    ("freeze_s", None, _SECONDS),
    ("swap_rate_hz", None, "a finite number >= 0 [1/s]"),
    ("swap_s", None, _SECONDS),
    ("state_latency_s", None, _SECONDS),
    ("solver_failure_rate", 1.0, "a probability in [0, 1]"),
)
# A latency longer than this is no fault of a station but a broken one; the sensors'
# buffers are sized by it.
MAX_FAULT_LATENCY_S = 1.0


def fault_errors(f: Faults, obstacle_names: typing.Sequence[str], simulated: bool,
                 method: str) -> str | None:
    """The first thing wrong with ``f`` as one line (field = value: expected ...), or None.
    ``simulated``: the station is the sim station (the sensor faults need it); ``method``
    the controller's (the solver failures need SEWB's QP)."""
    for name, top, expected in _FIELDS:
        value = getattr(f, name)
        real = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (real and math.isfinite(value) and value >= 0 and (top is None or value <= top)):
            return f"faults.{name} = {value!r}: expected {expected}"
    for name in ("mocap_latency_s", "state_latency_s"):
        total = getattr(f, name) + (f.mocap_jitter_s if name == "mocap_latency_s" else 0.0)
        if total > MAX_FAULT_LATENCY_S:
            return (f"faults.{name} = {getattr(f, name)!r}: expected at most "
                    f"{MAX_FAULT_LATENCY_S} s with its jitter")
    for rate, length in (("freeze_rate_hz", "freeze_s"), ("swap_rate_hz", "swap_s")):
        if getattr(f, rate) > 0 and not getattr(f, length) > 0:
            return (f"faults.{length} = {getattr(f, length)!r}: expected > 0 [s] with "
                    f"{rate} = {getattr(f, rate)!r}")
    if f.swap_pair or f.swap_rate_hz > 0:
        pair = list(f.swap_pair) or list(obstacle_names[:2])
        if len(pair) != 2 or pair[0] == pair[1]:
            return (f"faults.swap_pair = {f.swap_pair!r}: expected two different obstacles' "
                    f"names (the scenario has {list(obstacle_names)})")
        unknown = [n for n in pair if n not in obstacle_names]
        if unknown:
            return (f"faults.swap_pair = {f.swap_pair!r}: {unknown[0]!r} is no obstacle; "
                    f"expected names from {list(obstacle_names)}")
    if f.any_sensor_fault() and not simulated:
        return (f"faults.{next(n for n in f.names() if n != 'solver_failure_rate')}: the sensor "
                "faults are injected by the sim station; expected driver: !SimDriver (or "
                "remove it)")
    if f.solver_failure_rate > 0 and method != "sewb":
        return (f"faults.solver_failure_rate = {f.solver_failure_rate!r}: injected into "
                f"SEWB's QP; expected a controller built on it, not method {method!r}")
    return None


def swap_indices(f: Faults, obstacle_names: typing.Sequence[str]) -> tuple[int, int]:
    """The two spheres whose markers swap (indices into ``obstacles``)."""
    pair = list(f.swap_pair) or list(obstacle_names[:2])
    return obstacle_names.index(pair[0]), obstacle_names.index(pair[1])


# ``sewb faults``: each row's name and its YAML overrides (applied over the scenario and
# --set). Each fault alone at the levels the README's fault table gives, then combined.
# Noise 0.003 m and no dropout are the shipped scenarios' own values (the "none" row).
FAULT_MATRIX: dict[str, str] = {
    "none": "",
    "noise 0.01 m": "driver: {measurement_noise_m: 0.01}",
    "noise 0.02 m": "driver: {measurement_noise_m: 0.02}",
    "dropout 0.2": "driver: {measurement_dropout: 0.2}",
    "dropout 0.5": "driver: {measurement_dropout: 0.5}",
    "mocap +20 ms": "faults: {mocap_latency_s: 0.02, mocap_jitter_s: 0.005}",
    "mocap +50 ms": "faults: {mocap_latency_s: 0.05, mocap_jitter_s: 0.01}",
    # the same latency told to the controller (the drives' own field, which it plans with)
    "mocap 50 ms planned": "driver: {drives: {mocap_latency_s: 0.05, mocap_jitter_s: 0.01}}",
    # 1 cm of noise told to the filter (predictor.measurement_noise_m), as a user sets it
    "noise 0.01 m told": ("driver: {measurement_noise_m: 0.01}\n"
                          "predictor: {measurement_noise_m: 0.01}"),
    "outliers 1 %": "faults: {outlier_rate: 0.01, outlier_jump_m: 0.5}",
    "frozen 0.5 s": "faults: {freeze_rate_hz: 0.2, freeze_s: 0.5}",
    "swapped 0.2 s": "faults: {swap_rate_hz: 0.2, swap_s: 0.2}",
    "state +20 ms": "faults: {state_latency_s: 0.02}",
    "state +50 ms": "faults: {state_latency_s: 0.05}",
    "solver 1 %": "faults: {solver_failure_rate: 0.01}",
    "solver 10 %": "faults: {solver_failure_rate: 0.1}",
    # the target row: 1 cm noise, 20 % dropout, 50 ms of motion capture latency
    "noise+dropout+latency": ("driver: {measurement_noise_m: 0.01, measurement_dropout: 0.2}\n"
                              "faults: {mocap_latency_s: 0.05, mocap_jitter_s: 0.01}"),
    # the same station described to the controller: the filter's noise, the planned latency
    "noise+dropout+latency told": (
        "driver: {measurement_noise_m: 0.01, measurement_dropout: 0.2, "
        "drives: {mocap_latency_s: 0.05, mocap_jitter_s: 0.01}}\n"
        "predictor: {measurement_noise_m: 0.01}"),
    "all": ("driver: {measurement_noise_m: 0.01, measurement_dropout: 0.2}\n"
            "faults: {mocap_latency_s: 0.02, mocap_jitter_s: 0.005, outlier_rate: 0.01, "
            "freeze_rate_hz: 0.2, swap_rate_hz: 0.2, state_latency_s: 0.02, "
            "solver_failure_rate: 0.01}"),
}

"""The registry of methods: what the controller runs instead of SEWB, or adds to it.

The control layer is the paper's controller and nothing else: it imports no baseline.
A baseline reaches it through this registry, in one of two forms:

- a **plug-in** changes SEWB's own primary QP. It is switched on by a boolean field of
  :class:`~sewb_drake.scene.scenario.ControllerConfig` (its ``flag``, one of
  :data:`~sewb_drake.scene.scenario.PLUGIN_FLAGS`); it may add constraint families
  (placed after the ACI rows, before the joint limits), name which of them are
  *directional* (soft like the ACI rows, dropped by the same fallbacks), and shape the
  reference the QP tracks. The circulation CBF and the double CBF are plug-ins.
- a **method** replaces the SEWB policy by its own (``ControllerConfig.method``): NEO and
  the MPC. The diagram asks :func:`make_policy` for the policy of a config.

``sewb_drake.baselines`` registers its four when it is imported (the diagram layer does).
A config that asks for a plug-in or a method nobody registered is refused with its name.
"""

from __future__ import annotations

import dataclasses as dc
import typing
from collections.abc import Callable

from sewb_drake.errors import ScenarioError
from sewb_drake.scene.scenario import PLUGIN_FLAGS, ControllerConfig


def _no_families(config: ControllerConfig) -> list:
    return []


@dc.dataclass(frozen=True)
class Plugin:
    """A change to SEWB's primary QP, on while ``getattr(config, flag)`` is true."""

    flag: str
    # its constraint families for a config, in row order (objects with
    # compute_qp_inequalities(tick) -> Rows)
    families: Callable[[ControllerConfig], list] = _no_families
    # the names (Rows.family) of its directional families: a base family writes at most
    # one row per obstacle, an arm family at most one row
    base_directional: tuple[str, ...] = ()
    arm_directional: tuple[str, ...] = ()
    # (tick: constraints.Tick, config) -> the reference u_ref (9) the QP tracks instead of
    # the nominal's u_d; or None
    shape_reference: Callable[..., typing.Any] | None = None


@dc.dataclass(frozen=True)
class Method:
    """A policy that replaces SEWB's: ``make(config=, limits=, nominal=, num_spheres=)``
    returns an object with ``command(...)`` as the diagram calls it; it ticks at the
    config's ``rate_field`` [Hz]."""

    name: str
    make: Callable[..., typing.Any]
    rate_field: str = "rate_hz"


_PLUGINS: dict[str, Plugin] = {}
_METHODS: dict[str, Method] = {}
SEWB = "sewb"  # ControllerConfig.method of the paper's controller, built by the diagram


def register_plugin(plugin: Plugin) -> None:
    if plugin.flag not in PLUGIN_FLAGS:
        raise ValueError(f"Plugin.flag = {plugin.flag!r}: expected one of {PLUGIN_FLAGS}")
    _PLUGINS[plugin.flag] = plugin


def register_method(method: Method) -> None:
    if method.name == SEWB:
        raise ValueError(f"Method.name = {method.name!r}: the paper's controller's own name")
    _METHODS[method.name] = method


def plugins_of(config: ControllerConfig) -> tuple[Plugin, ...]:
    """The plug-ins a config switches on, in PLUGIN_FLAGS' order."""
    on = []
    for flag in PLUGIN_FLAGS:
        if getattr(config, flag):
            plugin = _PLUGINS.get(flag)
            if plugin is None:
                raise ScenarioError(f"controller.{flag} = true: expected a registered plug-in "
                                    f"{flag!r} (import sewb_drake.baselines)")
            on.append(plugin)
    return tuple(on)


def method_of(config: ControllerConfig) -> Method | None:
    """The method that replaces SEWB's policy for ``config.method``; None for SEWB."""
    if config.method == SEWB:
        return None
    method = _METHODS.get(config.method)
    if method is None:
        raise ScenarioError(f"controller.method = {config.method!r}: expected {SEWB!r} or a "
                            f"registered method ({', '.join(sorted(_METHODS)) or 'none'}; "
                            "import sewb_drake.baselines)")
    return method


def directional_families(config: ControllerConfig) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(base, arm): the names of the directional families of a config: the ACI's, then its
    plug-ins'. The fallbacks drop the arm's first, then both."""
    base, arm = ["base_aci"], ["arm_aci"]
    for plugin in plugins_of(config):
        base += plugin.base_directional
        arm += plugin.arm_directional
    return tuple(base), tuple(arm)

"""The paper's baselines (Table 1), each a plug-in or a method of ``control.methods``.

- ``circulation.py``: the circulation CBF (Gonçalves et al.), rows added to SEWB's QP;
- ``double_cbf.py``: the double CBF (Reis et al.), a shaped reference for SEWB's QP;
- ``neo.py``: NEO (Haviland & Corke), its own single QP;
- ``mpc.py``: a receding-horizon MPC over the linearized kinematics.

Importing this package registers all four (:func:`register`); nothing in ``control``
imports it.

May import: ``control``, ``model``, ``scene`` and ``errors``.
"""

from sewb_drake.baselines import circulation, double_cbf, mpc, neo
from sewb_drake.control.methods import Method, Plugin, register_method, register_plugin
from sewb_drake.scene.scenario import NominalConfig


def _families_circulation(config) -> list:
    return [circulation.BaseCirculation(config), circulation.ArmCirculation(config)]


def _make_neo(*, config, limits, nominal, num_spheres):
    return neo.NeoPolicy(config=config, nominal=nominal or NominalConfig(), limits=limits,
                         num_spheres=num_spheres)


def _make_mpc(*, config, limits, nominal, num_spheres):
    return mpc.MpcPolicy(config=config, limits=limits)


def register() -> None:
    """Registers the four baselines (again: the same entries)."""
    register_plugin(Plugin(flag="circulation", families=_families_circulation,
                           base_directional=("base_circulation",),
                           arm_directional=("arm_circulation",)))
    register_plugin(Plugin(flag="double_cbf", shape_reference=double_cbf.shape_nominal))
    register_method(Method(name="neo", make=_make_neo))
    register_method(Method(name="mpc", make=_make_mpc, rate_field="mpc_rate_hz"))


register()

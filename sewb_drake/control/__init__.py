"""The control layer: the paper's SEWB controller, and nothing else.

``sewb`` (the policy: the primary QP and its fallbacks), ``constraints`` (the constraint
families, one class and one method each), ``barriers`` and ``scene_barriers`` (the CBFs'
values and gradients), ``aci`` (the Adaptive Cyclic Inequality), ``nominal`` (the
holistic whole-body nominal), ``qp`` and ``daqp_c`` (the QP solvers, DAQP's C binding),
``escape`` and ``landing`` (the brake's escape and the falling-ball barrier),
``methods`` (the registry through which baselines reach the policy).

May import: ``model``, ``scene`` and ``errors``; never ``baselines``.
"""

"""The application: what a user runs.

``cli`` (the ``sewb`` command), ``run`` (a simulated run and its folder),
``hardware_run`` (a run on a robot), ``bench`` and ``sweep`` (randomized trials and
parameter sweeps), ``plots``, ``visualization`` (Meshcat and the HTML replay),
``host`` (what machine a figure was measured on) and ``cells`` (reading results).

May import: every layer.
"""

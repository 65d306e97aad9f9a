"""The controller as a Drake diagram.

``systems`` (the thin LeafSystems: the SEWB controller, the nominal, the task
sequencer, the model's positions), ``controller`` (MakeController: the controller's
diagram, predictor included) and ``profiling`` (the tick's per-part timer, which the
systems fill in their tick).

May import: ``baselines``, ``control``, ``model``, ``scene`` and ``errors``.
"""

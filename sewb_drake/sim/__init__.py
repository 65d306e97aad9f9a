"""The station and the run's monitor.

``station`` (MakeStation: the simulated robot, obstacles and motion capture, or a
hardware driver's station behind the same ports) and ``monitor`` (the run monitor: the
ground truth's distances, threats, the log and the metrics).

May import: ``drivers``, ``diagram``, ``baselines``, ``control``, ``model``, ``scene``
and ``errors``.
"""

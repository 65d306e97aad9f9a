"""The scene: what a run is about, as typed dataclasses loaded from YAML.

``scenario`` (the Scenario and its configs: robot, start, task, controller, predictor,
the sim driver; presets and checks), ``obstacles`` (static obstacles and the obstacle
motions), ``yaml_fields`` (a bad field named with its path and value), ``ros_driver``
and ``fci_driver`` (the hardware drivers' configs, no ROS or libfranka import).

May import: ``sewb_drake.errors`` only.
"""

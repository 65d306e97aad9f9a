"""The model: the robot and what the controller knows of the world.

``robot`` (the mobile Panda's MultibodyPlant, limits, the input map N(phi)),
``kinematic_tree`` and ``kinematics`` (forward kinematics and Jacobians without Drake's
per-call overhead), ``world_model`` (the controller's own plant and SceneGraph: robot,
statics, tracked spheres), ``primitive_distances`` (the closed-form signed distances of
the default fast path) and ``predictor`` (the Kalman obstacle predictor, a LeafSystem).

May import: ``scene`` and ``errors``.
"""

"""sewb_drake: the SEWB whole-body CBF-QP controller of a mobile manipulator, on Drake.

The package is layered; a layer imports only the layers below it (tests/test_layers.py
keeps it so):

=============  ==========================================================  =============
layer          what it holds                                               may import
=============  ==========================================================  =============
``errors``     the exceptions every layer raises                           nothing
``scene``      scenario dataclasses, obstacle motions, driver configs      errors
``model``      robot, kinematics, closed-form distances, world, predictor  scene
``control``    the SEWB policy: constraint families, barriers, ACI,        model, scene
               nominal, QP, escape and landing; the methods' registry
``baselines``  NEO, MPC, circulation CBF, double CBF (registered plug-ins) control
``diagram``    the controller's LeafSystems and its diagram's builder      baselines
``drivers``    the ROS 1 and FCI drivers behind the station's ports        model, scene
``sim``        the station (simulated robot, or a driver's) and monitor    diagram,
                                                                           drivers
``app``        the command line, runs, bench, sweep, plots, replay         everything
=============  ==========================================================  =============

("may import" includes the layers below the one named.)
"""

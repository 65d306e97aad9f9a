"""Station drivers for hardware: the robot and motion capture behind the station's ports.

``ros_station`` (the Drake systems and ``make_ros_station``), ``ros_link`` (rospy
publishers, subscribers and the watchdog), ``ros_base`` (the base and obstacles over ROS
for the FCI station), ``measurements``, ``ros_messages`` and ``safety`` (plain functions
and classes, testable without ROS) and ``fake_robot`` (a ROS node standing in for the
robot and motion capture in tests); ``fci_arm`` (libfranka's 1 kHz loop, the command
shaper and watchdog), ``base_source`` (where the FCI station's base comes from) and
``fci_station`` (``make_fci_station``). Their configs are in ``sewb_drake.scene``.

May import: ``model``, ``scene`` and ``errors``.
"""

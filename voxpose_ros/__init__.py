"""The voxpose ROS 2 node suite: thin rclpy adapters around ``voxpose_core``.

One node per module, each with a ``main()`` (a console entry point): ``recorder``, ``player``,
and the pipeline's ``carver`` and ``estimator``. ``runtime`` holds what they share (start-up,
signals, parameter files, spin), ``qos`` the QoS profiles, ``launch`` the ``voxpose launch``
supervisor. Importing this package does not import rclpy.
"""

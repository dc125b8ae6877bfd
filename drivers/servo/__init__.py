"""PA-10 servo link: seven CiA 402 joint drives over CANopen.

``link.ServoLink`` is the interface (read its docstring first): power states,
the confirmed quick stop, feedback; ``cycle`` its cycle thread and setpoint
stream, ``homing`` drive-side homing; ``canopen_link.CanopenServoLink`` the
backend, ``cia402`` the pure codec, ``config.ServoConfig`` the configuration.
"""

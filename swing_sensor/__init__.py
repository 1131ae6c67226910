"""TwinLift swing sensor: the cargo Pi's IMU -> MQTT service (see README.md).

Modules: ``witmotion`` (frame codec), ``payload`` (wire format, imported by the
ground station), ``receiver`` and ``clock`` (receiving: validation, order,
freshness; imported by the ground station), ``mqtt_address`` (broker URL,
credentials, TLS; imported by the ground station), ``acl`` (the broker's
identities and ACL), ``broker`` and ``pki`` (mosquitto / embedded amqtt, TLS, for
every part of TwinLift), ``imu``, ``estimator``, ``calibration``, ``config``,
``serial_io``, ``session``, ``publisher``, ``service``, ``monitor``, ``pty_imu``
(emulated IMU for tests) and ``cli``.
"""

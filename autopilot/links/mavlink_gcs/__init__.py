"""The MAVLink 2 ground-station link (QGroundControl, MAVProxy, MAVSDK, pymavlink scripts), as one package.

``link.py`` is the shell (the socket's thread and its bounded tick, the dispatch of what is received,
STATUSTEXT, signing, the submission token bucket); it composes one room per MAVLink microservice:
``rates.py`` (heartbeat, message intervals, the stream scheduler), ``params.py`` (the parameter protocol),
``commands.py`` (COMMAND_LONG/INT and their acknowledgements), ``setpoints.py`` (SET_ATTITUDE_TARGET) and
``modes.py`` (modes and offboard). A room sees the shell only through the narrow port of ``port.py``
(reply, text, submit, counters) and never imports ``link.py``; ``streams.py`` and ``position.py`` are the
pure builders of the messages the link sends.

It may import ``protocols`` and, of the autopilot, what a ground station may reach: the core's public
surface (``core.py``), the command kinds (``commands.py``), the records and the parameter table; nothing of
the autopilot imports it but the process shell (``app.py``).
"""

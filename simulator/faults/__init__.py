"""The simulator's faults, as one package: what can go wrong, when, and what it does.

``catalogue.py`` declares every fault (its arguments, ranges, units and meaning) once; ``timeline.py`` starts
and ends them at step boundaries, from the scenario's ``[[simulator.events]]`` and the ground station's
requests; ``effects.py`` is what the active faults do to the plant, the commands and the sensors;
``link.py`` the faults of the simulator's side of its link (loss, delay, corruption); ``service.py`` the
simulator's own zenoh session that serves ``vtav/<id>/sim/...``.

The catalogue imports nothing of the project; the rest import it, ``protocols`` and the simulator's own
modules (``config``, ``vehicle``, ``sensors``); ``config`` reads the scenario's events with ``timeline.py``. The
process shell (``app.py``) and the world (``world.py``) drive the faults; nothing here imports them.
"""

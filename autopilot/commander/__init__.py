"""The commander: what the vehicle may do and does, apart from the laws that fly it.

``arming.py`` (the Commander: arming, disarming and the pre-arm checks, automatic arming at release),
``commands.py`` (the command queue of every source, each command checked on arrival and in full at a step
boundary, with the vehicle's envelope), ``flight.py`` (the flight mode: hold, takeoff, land, idle, and the
references they give), ``land_detector.py`` (on the ground, maybe landed, landed, in the air), ``failsafe.py``
(the monitors: sensor timeout, attitude, estimator, saturation, and what a trip does) and ``battery.py`` (the
pack's levels and the critical action). Each room returns its decisions (arm, disarm, land, refuse, a limit
cycle); the core's step (``core.py``) acts on them; none calls back up.

It imports ``protocols``, the parameter table (``autopilot.params``) and, for the command queue, the
binding's refusals (``params/binding.py``), the step's messages and record (``messages.py``, ``record.py``);
the core, the binding and the links import it.
"""

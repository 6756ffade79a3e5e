"""The plumbing both processes and the tools share, on the ground floor beside ``protocols`` (it imports only
``protocols``): every command line's number and path types (``arguments.py``), where the scenario files are
(``scenarios.py``) and how a scenario section is checked (``schema.py``), a run's rate and kinematics
(``run_settings.py``), the real-time loops' scheduling (``scheduling.py``), the cap on a run's logs
(``logbudget.py``), the loops' gap histograms (``loop_gaps.py``), each thread's CPU (``thread_cpu.py``),
records that keep their newest entries and count the rest (``bounded_log.py``), files written whole or not at
all (``files.py``), and the zenoh session with its security: the secrets, TLS, authentication and access
control of a secure stack (``zenoh_session.py``, ``zenoh_security.py``).

``protocols`` holds what goes on a wire or into a file; this package, how the processes run.
"""

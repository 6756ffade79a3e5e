"""The autopilot's ground-station interfaces, each on its own threads and reaching the core only through
its public surface: the zenoh node (``zenoh_node``) and the MAVLink 2 ground-station link (``gcs_link``, a
shell composing one room per microservice: ``gcs_rates``, ``gcs_params``, ``gcs_commands``,
``gcs_setpoints``, ``gcs_modes``, each seeing the shell only through ``gcs_port``, never importing it; the
messages it sends are built in ``gcs_streams``)."""

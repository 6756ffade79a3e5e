"""The autopilot's ground-station interfaces, each on its own threads and reaching the core only through
its public surface: the zenoh node (``zenoh_node``) and the MAVLink 2 ground-station link (the package
``mavlink_gcs``)."""

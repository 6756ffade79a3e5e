"""The zenoh ground station: a Python client (gcs.client) and the `vtav gcs` command line (gcs.cli)."""

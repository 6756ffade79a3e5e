"""Campaigns of scenario runs (``vtav sweep``): a sweep file names a scenario, the controllers, the seeds and
the axes; every point is resolved into a complete scenario and validated before anything runs, then each runs
through the scenario runner (real processes, lockstep) as a Dask task, locally or on a cluster, and becomes a
row of a Parquet dataset. ``docs/sweeps.md`` has the file, the modes and the columns."""

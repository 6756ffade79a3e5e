"""Unit tests of the plumbing (plumbing/): the command lines' types, scheduling, the log budget, a run's
settings, the zenoh session and its security."""

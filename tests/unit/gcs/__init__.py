"""Unit tests of the ground station (gcs/): the viewers' layout, a run read for them, their command lines."""

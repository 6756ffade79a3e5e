"""Unit tests of the simulator's modules (simulator/), each layer alone."""

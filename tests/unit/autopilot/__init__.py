"""Unit tests of the autopilot's modules (autopilot/), each layer alone."""

"""Unit tests of the vtav command and its runners (vtav/): scenario expectations, sweeps, figures, vtav test,
vtav sitl's options."""

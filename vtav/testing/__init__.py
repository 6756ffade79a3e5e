"""Scenario tests: the ``[expect]`` table of a scenario file (:mod:`vtav.testing.expect`) and ``vtav test``,
which runs them on the sweep engine and reports them (:mod:`vtav.testing.cases`, :mod:`vtav.testing.report`)."""

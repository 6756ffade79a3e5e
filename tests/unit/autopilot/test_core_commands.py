"""Commands on the autopilot's core, in process: whatever a ground station sends, in any order, the core
keeps stepping; an acknowledged value reads back, a refusal says why and keeps the old value; what the
loop uses is always the binding of the values in the store.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot import config as apconfig
from autopilot.clock import DT_BOUNDS
from autopilot.core import Autopilot, Sample
from autopilot.params import BY_NAME, PARAMS, ParamStore
from autopilot.params.binding import BindError, bind
from plumbing.scenarios import resolve_scenario
from protocols import channels as ch

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
CFG = apconfig.load(resolve_scenario("hover"))


class Vehicle:
    """A core flying in process on level sensor samples (truth or EKF), one step per call."""

    def __init__(self, estimator: str = "truth", lockstep: bool = True) -> None:
        store = ParamStore(PARAMS)
        store.apply_overrides(CFG.params)
        store.set("EST_MODE", 1 if estimator == "truth" else 0)
        self.core = Autopilot(CFG, store, 1000.0, lockstep=lockstep, say=lambda s: None)
        self.t_us = 1_000_000
        self.core.on_phase(ch.PHASE_FLIGHT, 0.0)
        for _ in range(3):
            self.step()

    def step(self, dt_us: int = 1000) -> list[float]:
        c = self.core
        self.t_us += dt_us
        c.on_truth(self.t_us * 1e-6, (0.01, -0.01, 0.0), (0.0, 0.0, 0.0))
        if self.t_us % 100_000 < dt_us:
            c.on_gps(self.t_us * 1e-6, 47.0, 8.0, 10.0, (0.0, 0.0, 0.0))
        out = c.step(Sample(self.t_us, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), (0.2, 0.0, 0.4), 10.0))
        c.after_reply()
        return out


def _values(p):
    """Values inside and at each end of the declared range, and some that are not accepted."""
    inside = (st.integers(int(p.min), int(p.max)) if p.type == "int"
              else st.floats(p.min, p.max, allow_nan=False, allow_infinity=False))
    return st.one_of(st.just(p.min), st.just(p.max), st.just(p.default), inside,
                     st.sampled_from([p.max * 2 + 1, p.min - 1, math.nan, math.inf, True, "1", None, 0.5]))


COMMANDS = st.one_of(
    st.sampled_from(PARAMS).flatmap(lambda p: st.tuples(st.just("param_set"), st.just(p.name), _values(p))),
    st.tuples(st.sampled_from(["arm", "disarm", "reset_adaptation", "land"])),
    st.tuples(st.just("disarm_force"), st.sampled_from([True, False, 1, "yes", None])),
    st.tuples(st.just("takeoff"), st.one_of(st.none(), st.floats(-5, 50), st.just(math.nan), st.just("3"))),
    st.tuples(st.just("controller"), st.sampled_from(["sac", "pid", "lqr", 1])),
    st.tuples(st.just("setpoint"), st.one_of(st.none(), st.floats(-0.6, 0.6), st.just(math.nan), st.just(3.0)),
              st.one_of(st.none(), st.floats(-50, 50), st.just(math.inf))),
)


def _send(core: Autopilot, cmd: tuple):
    kind = cmd[0]
    if kind == "param_set":
        return core.submit("param_set", source="test", name=cmd[1], value=cmd[2])
    if kind == "controller":
        return core.submit("controller", source="test", kind=cmd[1])
    if kind == "setpoint":
        return core.submit("setpoint", source="test", roll_rad=cmd[1], height_m=cmd[2])
    if kind == "disarm_force":
        return core.submit("disarm", source="test", force=cmd[1])
    if kind == "takeoff":
        return core.submit("takeoff", source="test", height_m=cmd[1])
    return core.submit(kind, source="test")


@pytest.mark.parametrize("estimator", ["truth", "imu"])
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands=st.lists(COMMANDS, min_size=1, max_size=25))
def test_any_command_sequence_keeps_the_core_stepping(estimator: str, commands: list) -> None:
    v = Vehicle(estimator)
    core, store = v.core, v.core.params
    for cmd in commands:
        before = store.as_dict()
        p = _send(core, cmd)
        controls = v.step()  # the step boundary applies it; nothing may escape
        assert p.done.is_set()
        assert all(math.isfinite(x) for x in controls)
        after = store.as_dict()
        if cmd[0] == "param_set":
            if p.error is None:
                d = BY_NAME[cmd[1]]
                assert after[cmd[1]] == p.result and float(p.result) == float(cmd[2])
                assert type(after[cmd[1]]) is (int if d.type == "int" else float)
                assert {k: x for k, x in after.items() if k != cmd[1]} == \
                    {k: x for k, x in before.items() if k != cmd[1]}
            else:
                assert after == before, p.error  # a refusal keeps the old value
                assert p.error  # and says why
        elif cmd[0] == "controller" and p.error is None:
            assert core.laws.controller_kind == cmd[1] and after["CTL_TYPE"] == ("sac", "pid").index(cmd[1])
        elif p.error is not None:
            assert after == before
        # what the loop uses is the binding of what the store holds
        assert dict(core.laws.binding.values) == after
        assert core.laws.controller_kind == ("sac", "pid")[after["CTL_TYPE"]]
        for _ in range(2):
            assert all(math.isfinite(x) for x in v.step())


def test_a_set_that_does_not_bind_is_refused_with_the_reason_and_the_loop_goes_on() -> None:
    v = Vehicle()
    core = v.core
    k_before = core.laws.binding.k_max
    p = core.submit("param_set", name="SAC_KP", value=0.0)
    v.step()
    assert p.error is not None and "SAC_KP" in p.error and "bound of the adaptive gain" in p.error
    assert "accepted" in p.error and core.params.get("SAC_KP") == 5.0 and core.laws.binding.k_max == k_before
    assert core.status().commands_refused == 1 and core.command_log[-1][-1] == p.error
    # two sets, each valid alone, invalid together: the second is refused at its step boundary
    a = core.submit("param_set", name="SAC_K_MAX", value=100.0)
    b = core.submit("param_set", name="SAC_KP", value=0.0)
    c = core.submit("param_set", name="SAC_K_MAX", value=0.0)
    v.step()
    assert a.error is None and b.error is None and c.error is not None
    assert core.params.get("SAC_K_MAX") == 100.0 and core.params.get("SAC_KP") == 0.0


def test_with_the_pid_flying_a_broken_sac_refuses_only_the_switch() -> None:
    v = Vehicle()
    core = v.core
    core.submit("controller", kind="pid")
    v.step()
    assert core.laws.controller_kind == "pid"
    p = core.submit("param_set", name="SAC_KP", value=0.0)
    v.step()
    assert p.error is None and core.laws.binding.sac is None
    q = core.submit("controller", kind="sac")
    v.step()
    assert q.error is not None and "SAC" in q.error and core.laws.controller_kind == "pid"


def test_an_exception_while_applying_is_a_refusal(monkeypatch) -> None:
    v = Vehicle()
    core = v.core

    class Broken:  # the real controller, but its reset fails (a defect, say)
        def __init__(self, real):
            self.real = real

        def __getattr__(self, name):
            return getattr(self.real, name)

        def reset(self):
            raise RuntimeError("boom")

    monkeypatch.setattr(core.laws, "controller", Broken(core.laws.controller))
    p = core.submit("reset_adaptation")
    v.step()
    assert p.error is not None and "internal error" in p.error and "boom" in p.error
    assert core.status().commands_refused == 1


def test_estimator_parameters_change_only_while_disarmed() -> None:
    v = Vehicle("imu")
    core = v.core
    core.commander.armed = True  # as if aligned and armed (the EKF cannot align on these few samples)
    p = core.submit("param_set", name="EST_MAG_STD", value=0.02)
    v.step()
    assert p.error is not None and "disarmed" in p.error and core.params.get("EST_MAG_STD") == 0.0126
    core.submit("disarm")
    v.step()
    assert not core.status().armed
    old_est = core.laws.est
    p = core.submit("param_set", name="EST_MAG_STD", value=0.02)
    v.step()
    assert p.error is None and core.laws.est is not old_est  # the estimator restarts with the new figure


def test_a_change_made_on_the_store_directly_is_bound_or_undone() -> None:
    v = Vehicle()
    core, store = v.core, v.core.params
    store.set("SAC_GAMMA", 500.0)
    v.step()
    assert core.laws.binding.values["SAC_GAMMA"] == 500.0
    store.set("SAC_KP", 0.0)  # does not bind: put back
    v.step()
    assert store.get("SAC_KP") == 5.0 and core.laws.binding.values["SAC_KP"] == 5.0


def test_controller_switch_is_stored_but_not_written_by_the_loop() -> None:
    v = Vehicle()
    seen = []
    v.core.params.subscribe(lambda n, o, x: seen.append((n, x)))
    p = v.core.submit("controller", kind="pid")
    v.step()
    assert p.result == "pid" and seen == [("CTL_TYPE", 1)]


def test_the_time_step_is_bounded_and_counted() -> None:
    v = Vehicle()
    core = v.core
    n0 = core.clock.dt_bounded
    v.step(dt_us=1000 * 50)  # 50 periods after the last sample (lost datagrams)
    assert core.clock.dt_bounded == n0 + 1
    v.step(dt_us=1000 * 3)  # within the bound
    assert core.clock.dt_bounded == n0 + 1
    assert DT_BOUNDS[1] * 1e-3 < 0.05


def test_bind_is_pure_and_names_the_derived_quantity() -> None:
    values = {p.name: p.default for p in PARAMS}
    a = bind(values, rate_hz=1000.0)
    b = bind(values, rate_hz=1000.0)
    assert a.k_max == b.k_max and a.values == b.values and a.mixer is not b.mixer
    with pytest.raises(BindError, match=r"the mixer .*CTL_TRIM"):
        bind({**values, "CTL_TRIM0": 0.0, "CTL_DECOUPLE": 1}, rate_hz=1000.0)
    with pytest.raises(BindError, match="bound of the adaptive gain"):
        bind({**values, "SAC_KP": 0.0}, rate_hz=1000.0)
    assert bind({**values, "SAC_KP": 0.0, "SAC_K_MAX": 50.0}, rate_hz=1000.0).k_max == 50.0
    slow = bind(values, rate_hz=500.0, delay_samples=1)
    assert slow.k_max < a.k_max  # the bound follows the rate and the delay


@pytest.mark.parametrize("first, second", [("sac", "pid"), ("pid", "sac")])
def test_a_switch_of_law_in_flight_is_bumpless(first: str, second: str) -> None:
    v = Vehicle()
    core = v.core
    assert core.status().armed
    core.submit("controller", kind=first)
    for _ in range(300):
        v.step()
    steady = [core._last_v()[0]]
    for _ in range(2):
        v.step()
        steady.append(core._last_v()[0])
    per_step = abs(steady[-1] - steady[-2])  # how much v moves in one step without a switch
    core.submit("controller", kind=second)
    v.step()
    assert core.laws.controller_kind == second and core.bumpless_switch is True
    jump = abs(core._last_v()[0] - steady[-1])
    assert jump <= 2 * per_step + 1e-9, (jump, per_step)
    assert abs(steady[-1]) > 10 * (2 * per_step + 1e-9)  # a fresh law at zero would have jumped


def test_a_diverging_law_never_puts_a_number_on_the_wire_that_cannot_be_sent(monkeypatch) -> None:
    from protocols import hil
    from protocols.mavlink_link import MavlinkLink

    v = Vehicle()
    core = v.core
    assert core.status().armed
    # what a law driven beyond reason by legal but silly values can produce
    monkeypatch.setattr(core.laws, "mixer", type("M", (), {"mix": lambda self, *a: (math.inf, math.nan, 1e40),
                                                     "trim_rad_s": core.laws.mixer.trim_rad_s})())
    link = MavlinkLink("udpout:127.0.0.1:9", 1, 1)
    try:
        controls = v.step()
        hil.hil_actuator_controls_frame(link, v.t_us, controls, 0, 0)  # packs as float32: no OverflowError
    finally:
        link.close()
    assert all(math.isfinite(c) and abs(c) < 3.4e38 for c in controls)
    assert core.cmd_limited == 1 and core._ctx.cmd[1] == 0.0


def test_a_real_time_boundary_never_binds_itself_the_change_waits_for_the_binders_thread(monkeypatch):
    import threading
    import time

    from autopilot import laws as laws_module

    v = Vehicle(lockstep=False)
    loop_thread = threading.get_ident()
    bound_on: list[int] = []
    real_bind = laws_module.bind

    def slow_bind(*a, **kw):  # a cold binding: the stability limit's search takes tens of ms
        bound_on.append(threading.get_ident())
        time.sleep(0.05)
        return real_bind(*a, **kw)

    monkeypatch.setattr(laws_module, "bind", slow_bind)
    first = v.core.submit("param_set", name="SAC_GAMMA", value=900.0)  # prepared on this thread at submit
    second = v.core.submit("param_set", name="SAC_KP", value=5.5)  # prepared against the old SAC_GAMMA: a miss
    bound_on.clear()
    t0 = time.perf_counter()
    v.step()
    assert time.perf_counter() - t0 < 0.04  # the step did not wait for a binding
    assert first.done.is_set() and first.error is None and not second.done.is_set()
    deadline = time.monotonic() + 5
    while not second.done.is_set():
        assert time.monotonic() < deadline
        v.step()
        time.sleep(0.001)
    assert second.error is None and v.core.params.get("SAC_KP") == 5.5 and v.core.params.get("SAC_GAMMA") == 900.0
    assert bound_on and loop_thread not in bound_on  # bound on the binder's thread only
    refused = v.core.submit("param_set", name="SAC_KP", value=0.0)  # refused by the binding, off the loop too
    deadline = time.monotonic() + 5
    while not refused.done.is_set():
        assert time.monotonic() < deadline
        v.step()
        time.sleep(0.001)
    assert refused.error and "refused" in refused.error and v.core.params.get("SAC_KP") == 5.5

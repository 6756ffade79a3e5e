"""The simulator's link faults as a pure model (``simulator/faults/link.py``) and their configuration: what each
fault does to a datagram, that the counts add up, that a datagram's fate is its index and the seed, that a
corrupted frame always fails its CRC, and that bad scenario values and options are refused by name.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from simulator import config as simconfig
from simulator.app import FINISH_COPIES, finish_copies, main
from simulator.config import LinkFaultConfig
from simulator.faults.link import N_DRAWS, REORDER_HOLD_S, FaultPath, corrupt, frame_payloads, streams

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FAR = 1e9  # a time by which everything waiting is due


class Rng:
    """Scripted uniforms: one row of N_DRAWS per datagram (defaults 0.99: nothing happens, no jitter)."""

    def __init__(self, rows) -> None:
        self.rows = [list(r) for r in rows]

    def random(self, n):
        assert n == N_DRAWS
        return np.array(self.rows.pop(0) if self.rows else [0.99] * n)


def row(**u) -> list[float]:
    """A datagram's uniforms by name: loss, corrupt, byte, xor, jitter, late, reorder, duplicate, copy."""
    names = ("loss", "corrupt", "byte", "xor", "jitter", "late", "reorder", "duplicate", "copy")
    return [u.get(k, 0.99) for k in names]


def feed(path: FaultPath, n: int, dt: float = 1e-3) -> list[tuple[float, bytes]]:
    """Push datagrams b'0', b'1', ... one every ``dt`` s; (time delivered, datagram) of everything, in order."""
    out = []
    for i in range(n):
        now = i * dt
        out += [(now, d) for d, _ in path.due(now)]
        out += [(now, d) for d, _ in path.push(str(i).encode(), now)]
    out += [(FAR, d) for d, _ in path.due(FAR)]
    return out


def frames(*msgs) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=220)
    out = []
    for m in msgs:
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def sensor(t_us: int, v: float = 1.0):
    return mavlink.MAVLink_hil_sensor_message(t_us, v, 0.0, -9.81, 0.0, v, 0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0,
                                              15.0, 0x1FFF, 0)


# --- each fault ------------------------------------------------------------------------------------------
def test_a_lost_datagram_never_leaves_and_a_clean_one_leaves_at_once():
    path = FaultPath(LinkFaultConfig(loss=0.5), Rng([row(loss=0.1), row()]))
    assert path.push(b"a", 0.0) == []
    assert path.push(b"b", 0.001) == [(b"b", None)]
    assert path.stats["dropped"] == 1 and path.stats["datagrams"] == 2 and path.pending() == 0


def test_a_late_datagram_is_overtaken_by_newer_ones():
    rows = [row(), row(late=0.0), row(), row()]
    out = feed(FaultPath(LinkFaultConfig(late=0.5, late_ms=12.0), Rng(rows)), 20)
    order = [d for _, d in out]
    assert order[:2] == [b"0", b"2"] and order.index(b"1") == 12  # 12 ms late: after the datagrams of 12 ms
    assert dict((d, t) for t, d in out)[b"1"] == pytest.approx(0.013)


def test_a_reordered_datagram_leaves_right_after_the_next_one():
    path = FaultPath(LinkFaultConfig(reorder=0.5), Rng([row(reorder=0.1)]))
    assert path.push(b"a", 0.0) == [] and path.pending() == 1
    assert path.push(b"b", 0.001) == [(b"b", None), (b"a", None)]
    assert path.stats["reordered"] == 1


def test_a_held_datagram_leaves_anyway_when_nothing_follows():
    path = FaultPath(LinkFaultConfig(reorder=0.5), Rng([row(reorder=0.1)]))
    path.push(b"a", 0.0)
    assert path.due(REORDER_HOLD_S / 2) == [] and path.next_due() == pytest.approx(REORDER_HOLD_S)
    assert path.due(REORDER_HOLD_S) == [(b"a", None)] and path.pending() == 0


def test_a_duplicate_leaves_twice_with_a_delay_of_its_own():
    cfg = LinkFaultConfig(duplicate=0.5, delay_ms=2.0, jitter_ms=10.0)
    path = FaultPath(cfg, Rng([row(duplicate=0.1, jitter=0.0, copy=0.5)]))
    assert path.push(b"a", 0.0) == []
    assert path.due(0.0021) == [(b"a", None)] and path.due(0.0071) == [(b"a", None)]
    assert path.stats["duplicated"] == 1 and path.stats["delayed"] == 1


def test_without_jitter_a_delay_keeps_the_order():
    out = feed(FaultPath(LinkFaultConfig(delay_ms=3.0), np.random.default_rng(1)), 50)
    assert [d for _, d in out] == [str(i).encode() for i in range(50)]
    assert all(t >= int(d) * 1e-3 + 3e-3 - 1e-12 for t, d in out)


def test_outside_its_window_the_path_passes_datagrams_through():
    path = FaultPath(LinkFaultConfig(loss=0.99), np.random.default_rng(1))
    assert all(path.push(b"x", 0.0, on=False) == [(b"x", None)] for _ in range(20))
    assert path.stats["dropped"] == 0 and path.stats["datagrams"] == 20
    cfg = LinkFaultConfig(loss=0.5, start_s=1.0, end_s=2.0)
    assert (cfg.covers(None), cfg.covers(0.5), cfg.covers(1.0), cfg.covers(1.99), cfg.covers(2.0)) == \
        (False, False, True, True, False)
    assert LinkFaultConfig(loss=0.1).covers(None) and not LinkFaultConfig().active


# --- the counts, the streams ---------------------------------------------------------------------------------
probability = st.floats(0.0, 0.9)
configs = st.builds(LinkFaultConfig, loss=probability, duplicate=probability, reorder=probability,
                    delay_ms=st.floats(0.0, 20.0), jitter_ms=st.floats(0.0, 20.0), late=probability,
                    late_ms=st.floats(0.0, 30.0), corrupt=probability)


@SETTINGS
@given(cfg=configs, seed=st.integers(0, 2**32 - 1))
def test_what_leaves_is_what_came_less_the_lost_plus_the_copies(cfg, seed):
    path = FaultPath(cfg, np.random.default_rng(seed))
    out = feed(path, 300)
    s = path.stats
    assert len(out) == s["datagrams"] - s["dropped"] + s["duplicated"] and path.pending() == 0
    assert s["late"] <= s["delayed"] and s["corrupted_frames"] >= 0
    assert all(t_prev <= t for (t_prev, _), (t, _) in zip(out, out[1:], strict=False))  # in order of time


@SETTINGS
@given(p=st.floats(0.0, 0.9), seed=st.integers(0, 2**32 - 1))
def test_the_share_lost_is_the_probability_within_five_standard_deviations(p, seed):
    n = 4000
    path = FaultPath(LinkFaultConfig(loss=p), np.random.default_rng(seed))
    feed(path, n)
    assert abs(path.stats["dropped"] - p * n) <= 5 * math.sqrt(n * p * (1 - p)) + 1


def test_the_fate_of_a_datagram_is_its_index_and_the_seed():
    send, _ = streams(7)
    lossy = feed(FaultPath(LinkFaultConfig(loss=0.3), send), 500)
    again = feed(FaultPath(LinkFaultConfig(loss=0.3), streams(7)[0]), 500)
    assert lossy == again
    # duplication on: the same datagrams are lost
    dup = feed(FaultPath(LinkFaultConfig(loss=0.3, duplicate=0.2), streams(7)[0]), 500)
    assert {d for _, d in dup} == {d for _, d in lossy} and len(dup) > len(lossy)
    other = feed(FaultPath(LinkFaultConfig(loss=0.3), streams(8)[0]), 500)
    assert {d for _, d in other} != {d for _, d in lossy}


def test_the_streams_of_the_link_are_neither_each_other_nor_the_sensor_noise():
    send, receive = streams(1)
    a, b = send.random(8), receive.random(8)
    noise = np.random.Generator(np.random.PCG64(1)).random(8)
    gps = np.random.Generator(np.random.PCG64(1 + 7919)).random(8)
    assert not np.array_equal(a, b) and not np.array_equal(a, noise) and not np.array_equal(b, noise)
    assert not np.array_equal(a, gps) and not np.array_equal(b, gps)


# --- corruption --------------------------------------------------------------------------------------------
@SETTINGS
@given(u_byte=st.floats(0.0, 1.0, exclude_max=True), u_xor=st.floats(0.0, 1.0, exclude_max=True),
       t_us=st.integers(0, 2**63 - 1), v=st.floats(-1e6, 1e6), gps=st.booleans())
def test_every_frame_of_a_corrupted_datagram_fails_its_crc(u_byte, u_xor, t_us, v, gps):
    msgs = [mavlink.MAVLink_heartbeat_message(0, 8, 0, 2 | (123 << 8), 4, 3), sensor(t_us, v)]
    if gps:
        msgs.append(mavlink.MAVLink_hil_gps_message(t_us, 3, 470000000, 80000000, 10000, 30, 50, 0, 0, 0, 0, 0, 10))
    fs = frames(*msgs)
    data = b"".join(fs)
    bad, n = corrupt(data, u_byte, u_xor)
    assert n == len(fs) and len(bad) == len(data) and bad != data
    assert [s for s, _ in frame_payloads(bad)] == [s for s, _ in frame_payloads(data)]  # the framing is intact
    mav = mavlink.MAVLink(None)
    i = 0
    for f in fs:
        with pytest.raises(mavlink.MAVError, match="CRC"):
            mav.decode(bytearray(bad[i:i + len(f)]))
        i += len(f)


def test_a_datagram_that_is_not_frames_has_one_byte_flipped():
    data = b"not mavlink at all"
    bad, n = corrupt(data, 0.5, 0.0)
    assert n == 1 and sum(a != b for a, b in zip(bad, data, strict=True)) == 1
    assert corrupt(b"", 0.5, 0.5) == (b"", 0) and frame_payloads(data) is None


def test_the_end_is_announced_until_all_copies_lost_is_below_one_in_a_million():
    assert finish_copies(LinkFaultConfig()) == FINISH_COPIES
    for loss in (0.1, 0.3, 0.9):
        n = finish_copies(LinkFaultConfig(loss=loss))
        assert loss ** n <= 1e-6 * (1 + 1e-9) and (n == FINISH_COPIES or loss ** (n - 1) > 1e-6)
    assert finish_copies(LinkFaultConfig(loss=0.999)) == 200


# --- the configuration ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("table,key,accepted", [
    ({"loss": 1.0}, "simulator.link.loss", "[0 .. 1)"),
    ({"corrupt": 1}, "simulator.link.corrupt", "[0 .. 1)"),
    ({"duplicate": 1.5}, "simulator.link.duplicate", "[0 .. 1]"),
    ({"delay_ms": -1}, "simulator.link.delay_ms", "[0 .. 10000]"),
    ({"jitter_ms": "2"}, "simulator.link.jitter_ms", "a number"),
    ({"late_ms": float("nan")}, "simulator.link.late_ms", "a number"),
    ({"start_s": 2.0, "end_s": 1.0}, "simulator.link.end_s", "after start_s = 2"),
    ({"los": 0.1}, "simulator.link.los", "did you mean 'loss'?"),
    ({"reorder": True}, "simulator.link.reorder", "a number"),
])
def test_a_bad_link_entry_names_the_file_the_key_and_what_is_accepted(table, key, accepted):
    with pytest.raises(simconfig.ConfigError) as e:
        simconfig.parse({"link": table}, "bad.toml")
    msg = str(e.value)
    assert msg.startswith(f"bad.toml: {key} = ") and accepted in msg, msg


values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10**6), st.text(max_size=3),
                   st.booleans(), st.none(), st.lists(st.floats(0, 1), max_size=2))


@SETTINGS
@given(key=st.sampled_from(["loss", "duplicate", "reorder", "late", "corrupt", "delay_ms", "jitter_ms",
                            "late_ms", "start_s", "end_s"]), value=values)
def test_any_value_of_a_link_key_is_taken_in_range_or_refused_by_name(key, value):
    try:
        cfg = simconfig.parse({"link": {key: value}}, "x.toml").link
    except simconfig.ConfigError as e:
        assert str(e).startswith(f"x.toml: simulator.link.{key} = ") and "accepted:" in str(e)
        return
    got = getattr(cfg, key)
    assert isinstance(got, float) and math.isfinite(got) and got == value
    if key in ("loss", "corrupt"):
        assert 0.0 <= got < 1.0
    elif key.endswith("_ms"):
        assert 0.0 <= got <= simconfig.LINK_MAX_MS
    elif not key.endswith("_s"):
        assert 0.0 <= got <= 1.0


@pytest.mark.parametrize("args,needle", [
    (["--link-loss", "1"], "argument --link-loss: '1' is out of range; accepted: a share from 0 to below 1"),
    (["--link-loss", "nan"], "argument --link-loss: 'nan' is not finite"),
    (["--link-delay-ms", "-3"], "argument --link-delay-ms: '-3' is out of range; accepted: milliseconds from 0 to"),
])
def test_bad_link_options_are_refused_with_what_is_accepted(args, needle, capsys, tmp_path):
    """Refused by the options' types (plumbing/arguments.py) before anything starts; what the runners give as
    a library (RunSpec) is checked again by simulator.config.set_link_faults."""
    from vtav.runner.sitl import REFUSED
    from vtav.runner.sitl import main as sitl_main

    for run in (lambda: main(["--scenario", "hover", *args, "--print-run-settings"]),
                lambda: sitl_main(["--log-dir", str(tmp_path / "logs"), "--zenoh", "off", *args])):
        with pytest.raises(SystemExit) as e:
            run()
        assert e.value.code == REFUSED and needle in capsys.readouterr().err and not (tmp_path / "logs").exists()


@pytest.mark.parametrize("loss,delay_ms,needle", [(1.0, None, "a probability in [0 .. 1)"),
                                                   (math.nan, None, "--link-loss"), (None, -3.0, "[0 .. 10000]")])
def test_the_library_refuses_the_same(loss, delay_ms, needle):
    from plumbing.schema import ConfigError

    with pytest.raises(ConfigError, match=re.escape(needle)):
        simconfig.set_link_faults(simconfig.parse({}, "x.toml"), loss=loss, delay_ms=delay_ms)


def test_the_options_are_taken_over_the_scenario():
    cfg = simconfig.parse({"link": {"loss": 0.2, "jitter_ms": 1.0}}, "x.toml")
    simconfig.set_link_faults(cfg, loss=0.1, delay_ms=2.0)
    assert (cfg.link.loss, cfg.link.delay_ms, cfg.link.jitter_ms) == (0.1, 2.0, 1.0) and cfg.link.active


def test_the_runners_hand_the_options_to_the_simulator(tmp_path):
    import argparse
    from pathlib import Path

    from plumbing.scenarios import resolve_scenario
    from protocols.kinds import ControllerKind, EstimatorMode
    from vtav.runner import run, sitl

    path = resolve_scenario("nominal")
    a = argparse.Namespace(scenario="hover", duration=0.0, instance=3, controller=None, gcs_link=None, zenoh=None,
                           link_loss=0.1, link_delay_ms=2.0)
    sim, ap = sitl.commands(a, tmp_path, simconfig.load(resolve_scenario("hover")))
    i = sim.index("--link-loss")
    assert sim[i:i + 4] == ["--link-loss", "0.1", "--link-delay-ms", "2.0"] and "--link-loss" not in ap
    spec = run.RunSpec(str(path), link_loss=0.25)
    sim, ap = run.commands(spec, Path(path), simconfig.load(path), ControllerKind.SAC, EstimatorMode.IMU, 1.0,
                           tmp_path, 4560)
    assert sim[sim.index("--link-loss") + 1] == "0.25" and "--link-delay-ms" not in sim and "--link-loss" not in ap
    with pytest.raises(simconfig.ConfigError, match="--link-delay-ms"):
        run.run(run.RunSpec(str(path), duration_s=1.0, out=tmp_path / "x", link_delay_ms=-1.0))
    assert not (tmp_path / "x").exists()  # refused before anything starts

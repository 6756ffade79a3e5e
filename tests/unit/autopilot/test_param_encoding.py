"""The parameter encoding of the MAVLink ground-station link (autopilot/links/mavlink_gcs/: params.py, streams.py):
every PARAM_VALUE is REAL32 with the value itself; a PARAM_SET of an integer is read right C-cast or bytewise
(every integer from -2**23 to 2**23 - 1, for every integer type it fits); the value field is taken from the
frame as it travelled; and the parameter room answers every refusal with PARAM_ERROR and its code before
the echo of the value in force.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import math
import os
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from autopilot.links.mavlink_gcs import params as gp
from autopilot.links.mavlink_gcs import streams as gs
from autopilot.params import PARAMS, ParamStore
from protocols.mavlink_link import LinkStats

pytestmark = pytest.mark.unit

M = mavlink
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None)
# each integer type: (struct format of its bytes, smallest, largest) within the unambiguous -2**23 .. 2**23 - 1
RANGES = {M.MAV_PARAM_TYPE_UINT8: ("<B", 0, 255), M.MAV_PARAM_TYPE_INT8: ("<b", -128, 127),
          M.MAV_PARAM_TYPE_UINT16: ("<H", 0, 65535), M.MAV_PARAM_TYPE_INT16: ("<h", -32768, 32767),
          M.MAV_PARAM_TYPE_UINT32: ("<I", 0, 2**23 - 1), M.MAV_PARAM_TYPE_INT32: ("<i", -2**23, 2**23 - 1)}


def f32(x: float) -> bytes:
    return struct.pack("<f", x)


def _typed_integers():
    return st.sampled_from(sorted(RANGES)).flatmap(
        lambda t: st.tuples(st.just(t), st.integers(RANGES[t][1], RANGES[t][2])))


# --- what is sent -----------------------------------------------------------------------------------------
def test_every_parameter_travels_as_real32_holding_its_value():
    for i, p in enumerate(PARAMS):
        for value in (p.default, p.min, p.max):
            m = gs.param_value((p, value), i, len(PARAMS))
            assert m.param_type == M.MAV_PARAM_TYPE_REAL32, p.name
            assert m.param_value == gs.to_float32(float(value)) and (m.param_index, m.param_count) == (i, len(PARAMS))
            if p.type == "int":
                assert m.param_value == value  # whole, exactly: 1 travels as 1.0, never as 1.4e-45
    assert not gs.CAPABILITIES & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def test_param_error_and_ping_reply_carry_what_the_protocols_ask():
    e = gs.param_error(245, 190, "NO_SUCH_PARAMETER_NAME", -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    back = mav.decode(bytearray(e.pack(mav)))
    assert back.get_type() == "PARAM_ERROR" and back.id == 345
    assert (back.target_system, back.target_component, back.param_id, back.param_index, back.error) == (
        245, 190, "NO_SUCH_PARAMETE", -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)  # the name cut to 16 characters
    client = M.MAVLink(None, srcSystem=245, srcComponent=190)
    request = mav.decode(bytearray(M.MAVLink_ping_message(123456789, 7, 0, 0).pack(client)))
    r = gs.ping_reply(request)
    assert (r.time_usec, r.seq, r.target_system, r.target_component) == (123456789, 7, 245, 190)


# --- what is received -------------------------------------------------------------------------------------
@SETTINGS
@given(_typed_integers(), st.booleans())
def test_an_integer_reads_as_itself_c_cast_or_bytewise(typed, sign_extended):
    ptype, n = typed
    fmt = RANGES[ptype][0]
    assert gp.set_value(ptype, f32(float(n))) == n  # C-cast
    raw = struct.pack(fmt, n)
    fill = b"\xff" if sign_extended and n < 0 else b"\x00"  # the rest of the field zero or sign-extended
    bytewise = raw + fill * (4 - len(raw))
    got = gp.set_value(ptype, bytewise)
    assert got == n and isinstance(got, int), (ptype, n, bytewise.hex())


@SETTINGS
@given(st.floats(width=32, allow_nan=False, allow_infinity=False))
def test_real32_reads_the_float_that_travelled_as_its_shortest_decimal(x):
    v = gp.set_value(M.MAV_PARAM_TYPE_REAL32, f32(x))
    assert gs.to_float32(v) == x and len(repr(v)) <= len(repr(x))
    assert math.isnan(gp.set_value(M.MAV_PARAM_TYPE_REAL32, f32(math.nan)))  # refused later, as not finite


def test_the_rule_is_the_float_exponent_and_beyond_2_23_an_integer_is_taken_c_cast():
    i32 = M.MAV_PARAM_TYPE_INT32
    assert gp.set_value(i32, f32(-0.0)) == 0 and gp.set_value(i32, bytes(4)) == 0
    assert gp.set_value(i32, f32(0.5)) == 0.5  # a C-cast fraction: the parameter's own check refuses it
    assert gp.set_value(i32, struct.pack("<i", 1065353216)) == 1  # the bits of 1.0f: C-cast, not bytewise
    assert gp.set_value(i32, struct.pack("<i", 2**23)) == struct.unpack("<f", struct.pack("<i", 2**23))[0]
    assert gp.set_value(M.MAV_PARAM_TYPE_UINT32, struct.pack("<I", 0x7FC00000)) == 0x7FC00000  # a NaN: bytewise


@pytest.mark.parametrize("ptype", [0, M.MAV_PARAM_TYPE_UINT64, M.MAV_PARAM_TYPE_INT64, M.MAV_PARAM_TYPE_REAL64, 11,
                                   255])
def test_a_64_bit_or_unknown_type_is_refused(ptype):
    with pytest.raises(gp.UnsupportedType, match="accepted: REAL32"):
        gp.set_value(ptype, f32(1.0))
    assert set(gp.INT_TYPES) == set(RANGES)


def _frame(raw4: bytes, ptype: int, name: bytes = b"FS_ACTION", v1: bool = False) -> bytes:
    """A PARAM_SET frame whose value field holds exactly ``raw4`` (pymavlink would pack a float, which may
    change a signalling NaN), CRC recomputed."""
    mav = M.MAVLink(None, srcSystem=245, srcComponent=190)
    if v1:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
    frame = bytearray(M.MAVLink_param_set_message(1, 1, name, 1.0, ptype).pack(mav, force_mavlink1=v1))
    start = 6 if v1 else 10
    frame[start:start + 4] = raw4
    crc = x25crc(bytes(frame[1:start + frame[1]]))
    crc.accumulate(bytes([M.MAVLink_param_set_message.crc_extra]))
    frame[start + frame[1]:start + frame[1] + 2] = struct.pack("<H", crc.crc)
    return bytes(frame)


@pytest.mark.parametrize("v1", [False, True])
def test_the_value_field_is_read_from_the_frame_as_it_travelled(v1):
    rx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    snan = struct.pack("<I", 0xFF800001)  # bytewise -8388607: a signalling NaN as a float32
    m = rx.decode(bytearray(_frame(snan, M.MAV_PARAM_TYPE_INT32, v1=v1)))
    assert gp.raw_value(m) == snan and gp.set_value(m.param_type, gp.raw_value(m)) == -8388607
    # MAVLink 2 drops trailing zero bytes: an all-zero PARAM_SET is one byte long on the wire
    z = M.MAVLink(None, srcSystem=245, srcComponent=190)
    m = rx.decode(bytearray(M.MAVLink_param_set_message(0, 0, b"", 0.0, 0).pack(z)))
    assert m.get_msgbuf()[1] == 1 and gp.raw_value(m) == bytes(4)
    built = M.MAVLink_param_set_message(1, 1, b"X", 2.5, 9)  # not received: its own float
    assert gp.raw_value(built) == f32(2.5)


# --- the parameter room, in process: codes and order of every refusal --------------------------------------
class _Link:
    """What ParamProtocol uses of the link: replies and texts recorded in order, submissions to the core."""

    TIMED_OUT = "not applied within 3 s (is the control loop running?)"

    def __init__(self, core, accept: bool = True) -> None:
        self.core, self.accept = core, accept
        self.stats = LinkStats(extra={"param_unknown": 0, "param_sets": 0, "param_sets_refused": 0})
        self.sent: list = []
        self.waiting: list = []

    def for_us(self, m) -> bool:
        return True

    def reply(self, *msgs) -> None:
        self.sent.extend(msgs)

    def text(self, severity, text, key=None) -> None:
        self.sent.append(text)

    def submit(self, kind, done, /, **args) -> bool:
        if self.accept:
            self.waiting.append((self.core.submit(kind, source="test", **args), done))
        return self.accept

    def settle(self) -> None:
        """A step boundary, then the answers of what it applied."""
        self.core.process_commands(0.0)
        for p, done in self.waiting:
            done(p.result, p.error, p.refusal) if p.done.is_set() else done(None, self.TIMED_OUT, None)
        self.waiting = []


def _received(raw4: bytes, ptype: int, name: bytes):
    return M.MAVLink(None, srcSystem=1, srcComponent=1).decode(bytearray(_frame(raw4, ptype, name)))


def _answers(link: _Link) -> list[str]:
    """What was sent, as ``ERROR <code>``, ``VALUE <name>=<value> <type>`` or the text."""
    out = []
    for x in link.sent:
        if isinstance(x, str):
            out.append(x)
        elif x.get_type() == "PARAM_ERROR":
            out.append(f"ERROR {x.param_id} {x.error}")
        else:
            out.append(f"VALUE {x.param_id}={x.param_value:g} {x.param_type}")
    link.sent.clear()
    return out


@pytest.fixture
def room():
    from tests.unit.autopilot.test_core_commands import Vehicle  # a core flying in process, armed

    v = Vehicle("truth")
    assert v.core.state()[0], "the test vehicle is armed"
    link = _Link(v.core)
    proto = gp.ParamProtocol(v.core, link)
    yield v, link, proto
    proto.close()


def test_sets_in_either_encoding_apply_and_are_echoed_as_real32(room):
    v, link, proto = room
    real32 = M.MAV_PARAM_TYPE_REAL32
    for raw, ptype, want in ((f32(1.0), real32, 1), (struct.pack("<i", 2), M.MAV_PARAM_TYPE_INT32, 2),
                             (f32(0.0), M.MAV_PARAM_TYPE_UINT8, 0), (b"\x01\x00\x00\x00", M.MAV_PARAM_TYPE_INT8, 1)):
        proto._on_set(_received(raw, ptype, b"FS_ACTION"))
        link.settle()
        assert v.core.params.get("FS_ACTION") == want and isinstance(v.core.params.get("FS_ACTION"), int)
        assert _answers(link) == [f"VALUE FS_ACTION={want} {real32}"]


def test_every_refusal_is_a_param_error_with_its_code_before_the_echo_of_the_value_in_force(room):
    v, link, proto = room
    store = v.core.params
    real32, err = M.MAV_PARAM_TYPE_REAL32, "ERROR"
    cases = [  # name, raw value, type, code, words of the reason
        (b"SAC_GAMMA", f32(1e6), real32, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "out of range"),
        (b"SAC_GAMMA", f32(math.nan), real32, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "not finite"),
        (b"FS_ACTION", f32(0.5), real32, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "not a whole number"),
        (b"FS_ACTION", struct.pack("<i", -1), M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
         "-1 is out of range"),
        (b"SAC_KP", f32(0.0), real32, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "the old value 5.0 stays"),
        (b"EST_GPS_VEL_STD", f32(0.2), real32, M.MAV_PARAM_ERROR_PERMISSION_DENIED, "only while disarmed"),
        (b"SAC_GAMMA", f32(900.0), M.MAV_PARAM_TYPE_REAL64, gp.MAV_PARAM_ERROR_TYPE_UNSUPPORTED, "param_type 10"),
    ]
    for name, raw, ptype, code, words in cases:
        old = store.get(name.decode())
        proto._on_set(_received(raw, ptype, name))
        link.settle()
        got = _answers(link)
        assert len(got) == 3, got
        assert got[0] == f"{err} {name.decode()} {code}", (name, got)
        assert words in got[1], got
        assert got[2] == f"VALUE {name.decode()}={gs.to_float32(old):g} {real32}", got
        assert store.get(name.decode()) == old
    # an unknown name: nothing to echo
    proto._on_set(_received(f32(1.0), real32, b"NO_SUCH"))
    assert _answers(link) == [f"{err} NO_SUCH {M.MAV_PARAM_ERROR_DOES_NOT_EXIST}",
                              "param set refused: unknown parameter 'NO_SUCH'"]
    assert link.stats.extra["param_sets_refused"] == len(cases) and link.stats.extra["param_unknown"] == 1


def test_over_the_rate_limit_is_denied_and_a_set_the_loop_did_not_apply_is_only_echoed(room):
    v, link, proto = room
    link.accept = False  # the link's token bucket is empty
    proto._on_set(_received(f32(900.0), M.MAV_PARAM_TYPE_REAL32, b"SAC_GAMMA"))
    got = _answers(link)
    assert got[0] == f"ERROR SAC_GAMMA {M.MAV_PARAM_ERROR_PERMISSION_DENIED}" and "too many requests" in got[1]
    link.accept = True
    proto._on_set(_received(f32(900.0), M.MAV_PARAM_TYPE_REAL32, b"SAC_GAMMA"))
    p, done = link.waiting.pop()
    done(None, link.TIMED_OUT)  # the loop has not applied it yet: it may still apply, so no PARAM_ERROR
    assert _answers(link) == [f"SAC_GAMMA: {link.TIMED_OUT}", f"VALUE SAC_GAMMA=1000 {M.MAV_PARAM_TYPE_REAL32}"]


def test_a_read_of_an_unknown_name_or_index_is_a_param_error(room):
    v, link, proto = room
    mav = M.MAVLink(None, srcSystem=245, srcComponent=190)
    rx = M.MAVLink(None, srcSystem=1, srcComponent=1)

    def read(name: bytes, index: int):
        proto._on_request_read(rx.decode(bytearray(M.MAVLink_param_request_read_message(1, 1, name, index)
                                                   .pack(mav))))
        return link.sent.pop() if len(link.sent) == 1 else link.sent

    e = read(b"NO_SUCH", -1)
    assert (e.get_type(), e.param_id, e.param_index, e.error) == ("PARAM_ERROR", "NO_SUCH", -1, 1)
    assert (e.target_system, e.target_component) == (245, 190)
    e = read(b"", len(PARAMS))
    assert (e.get_type(), e.param_id, e.param_index, e.error) == ("PARAM_ERROR", "", len(PARAMS), 1)
    ok = read(b"FS_ATT_EN", -1)
    assert (ok.get_type(), ok.param_value, ok.param_type) == ("PARAM_VALUE", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert len(ParamStore(PARAMS)) == len(PARAMS)

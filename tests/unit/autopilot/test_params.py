"""Unit tests of the parameter table (schema, generated docs) and the validated store."""

from __future__ import annotations

import math
import re
import threading
from pathlib import Path

import pytest

from autopilot.control import PID_DEFAULTS, SAC_DEFAULTS
from autopilot.params import GROUPS, PARAMS, ParamDef, ParamError, ParamStore
from autopilot.params import docs as params_docs

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[3]
NAME_RE = re.compile(r"^[A-Z][A-Z0-9]*_[A-Z0-9_]+$")

REQUIRED = """
SAC_KP SAC_KI SAC_KD SAC_GAMMA SAC_SIGMA SAC_K0 SAC_PFC_Q SAC_PFC_P SAC_K_MAX SAC_KMAX_MRG SAC_DEADZONE
PID_KP PID_KI PID_KD CTL_TYPE CTL_DECOUPLE CTL_CLAMP CTL_TRIM0 CTL_TRIM1 CTL_TRIM2
VEH_MASS VEH_IXX VEH_IYY VEH_IZZ VEH_ARM_A VEH_ARM_B VEH_ARM_L0 VEH_ALPHA0 VEH_ALPHA1 VEH_ALPHA2 VEH_OMEGA_MAX
HGT_HOLD_EN HGT_KP HGT_KD VEL_HOLD_EN VEL_KP VEL_MAX_TILT
EST_MODE EST_GPS_VEL_STD EST_GPS_POS_STD EST_MAG_STD EST_GYR_NOISE EST_ACC_NOISE EST_GBIAS_RW
FS_SENS_TO FS_ACTION FS_DESC_THR FS_ATT_EN FS_ATT_MAX FS_EST_EN FS_EST_MAX TEL_RATE_HZ TEL_STATUS_HZ COM_AUTO_ARM
""".split()


# --- the table --------------------------------------------------------------------------------------


def test_generated_docs_are_fresh() -> None:
    path = REPO / "docs" / "parameters.md"
    assert path.exists(), "docs/parameters.md is missing; run `python -m autopilot.params.docs`"
    assert path.read_text(encoding="utf-8") == params_docs.render_markdown(), (
        "docs/parameters.md is stale; run `python -m autopilot.params.docs`"
    )


def test_docs_have_a_generated_header_and_one_row_per_parameter() -> None:
    text = params_docs.render_markdown()
    assert "Generated" in text.splitlines()[2] and "python -m autopilot.params.docs" in text
    rows = [line for line in text.splitlines() if line.startswith("| `") and "_` |" not in line[:12]]
    assert [r.split("`")[1] for r in rows] == [p.name for p in PARAMS]
    assert "| `SAC_GAMMA` | gamma | float | 1000 | 0 | 1e5 |" in text


def test_docs_check_mode_detects_stale_page(tmp_path: Path) -> None:
    page = tmp_path / "parameters.md"
    page.write_text("old\n", encoding="utf-8")
    assert params_docs.main(["--check", "--output", str(page)]) == 1
    assert params_docs.main(["--output", str(page)]) == 0
    assert params_docs.main(["--check", "--output", str(page)]) == 0


def test_required_parameters_are_declared_once() -> None:
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    missing = sorted(set(REQUIRED) - set(names))
    assert not missing, f"missing parameters: {missing}"


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: p.name)
def test_parameter_schema(p: ParamDef) -> None:
    assert len(p.name) <= 16, f"{p.name}: {len(p.name)} characters; at most 16"
    assert NAME_RE.match(p.name), f"{p.name}: not upper case with a group prefix"
    assert any(p.name.startswith(g) for g in GROUPS), f"{p.name}: no declared group prefix"
    assert p.group in GROUPS
    assert p.type in ("float", "int")
    expected = int if p.type == "int" else float
    for field in ("default", "min", "max"):
        value = getattr(p, field)
        assert type(value) is expected, f"{p.name}.{field}: {value!r} is not {p.type}"
        assert math.isfinite(value)
    assert p.min < p.max, f"{p.name}: empty range"
    assert p.min <= p.default <= p.max, f"{p.name}: default {p.default} outside [{p.min}, {p.max}]"
    assert p.description and "\n" not in p.description
    assert isinstance(p.unit, str)
    if p.type == "int" and p.name.endswith("_EN"):
        assert (p.min, p.max) == (0, 1)


def test_defaults_are_the_papers_and_the_briefs() -> None:
    d = {p.name: p for p in PARAMS}
    sac = {k: d[f"SAC_{n}"].default for k, n in (("kp", "KP"), ("ki", "KI"), ("kd", "KD"), ("gamma", "GAMMA"),
                                                   ("sigma", "SIGMA"), ("k0", "K0"), ("pfc_q", "PFC_Q"),
                                                   ("pfc_p", "PFC_P"))}
    assert sac == SAC_DEFAULTS
    assert {k: d[f"PID_{k.upper()}"].default for k in PID_DEFAULTS} == PID_DEFAULTS
    assert [d[f"CTL_TRIM{i}"].default for i in range(3)] == [5.4249] * 3
    assert d["VEH_ARM_A"].default == pytest.approx(0.2 / math.sqrt(3))
    assert d["VEH_ARM_L0"].default == pytest.approx(2 * d["VEH_ARM_A"].default)
    assert d["VEH_IZZ"].default == pytest.approx(3 / 25) and d["VEH_IXX"].default == pytest.approx(1 / 25)
    assert (d["SAC_K_MAX"].default, d["SAC_KMAX_MRG"].default, d["SAC_DEADZONE"].default) == (0.0, 0.7, 0.0)
    assert (d["TEL_RATE_HZ"].default, d["TEL_RATE_HZ"].min, d["TEL_RATE_HZ"].max) == (50.0, 1.0, 1000.0)
    assert (d["FS_SENS_TO"].default, d["FS_ATT_MAX"].default, d["FS_ATT_EN"].default) == (0.1, 1.0, 1)
    assert (d["CTL_TYPE"].max, d["FS_ACTION"].max, d["HGT_HOLD_EN"].default) == (1, 3, 0)
    assert d["FS_ACTION"].default == 3  # a tripped monitor lands the vehicle; zero thrust is an experiment's
    symbols = {p.name: p.symbol for p in PARAMS}
    assert symbols["SAC_GAMMA"] == "gamma" and symbols["VEH_OMEGA_MAX"] == "Omega"
    assert symbols["CTL_TRIM1"] == "omega_1t" and symbols["SAC_K0"] == "K(0)"


# --- the store ----------------------------------------------------------------------------------------


def test_get_set_and_type_conversion() -> None:
    store = ParamStore()
    assert store.get("SAC_GAMMA") == 1000.0
    assert store.set("SAC_GAMMA", 2000) == 2000.0 and type(store.get("SAC_GAMMA")) is float
    assert store.set("CTL_TYPE", 1.0) == 1 and type(store.get("CTL_TYPE")) is int
    assert store["CTL_TYPE"] == 1 and "CTL_TYPE" in store and len(store) == len(PARAMS)


@pytest.mark.parametrize(
    "name, value, pattern",
    [
        ("SAC_GAMMA", 1e9, r"^SAC_GAMMA: 1e9 is out of range; accepted: 0 \.\. 1e5 \(float\)$"),
        ("SAC_GAMMA", -1.0, r"^SAC_GAMMA: -1 is out of range; accepted: 0 \.\. 1e5 \(float\)$"),
        ("SAC_GAMMA", math.nan, r"^SAC_GAMMA: nan is not finite; accepted: 0 \.\. 1e5 \(float\)$"),
        ("SAC_GAMMA", math.inf, r"^SAC_GAMMA: inf is not finite"),
        ("SAC_GAMMA", "1000", r"^SAC_GAMMA: '1000' is not a number; accepted: 0 \.\. 1e5 \(float\)$"),
        ("SAC_GAMMA", None, r"^SAC_GAMMA: None is not a number"),
        ("CTL_TYPE", True, r"^CTL_TYPE: True is not a number; accepted: 0 \.\. 1 \(int\)$"),
        ("CTL_TYPE", 0.5, r"^CTL_TYPE: 0\.5 is not a whole number; accepted: 0 \.\. 1 \(int\)$"),
        ("CTL_TYPE", 2, r"^CTL_TYPE: 2 is out of range; accepted: 0 \.\. 1 \(int\)$"),
        ("FS_ACTION", -1, r"^FS_ACTION: -1 is out of range; accepted: 0 \.\. 3 \(int\)$"),
    ],
)
def test_refused_values_keep_the_old_value(name: str, value: object, pattern: str) -> None:
    store = ParamStore()
    old = store.get(name)
    with pytest.raises(ParamError, match=pattern):
        store.set(name, value)
    assert store.get(name) == old
    assert issubclass(ParamError, ValueError)


def test_unknown_name_lists_close_matches() -> None:
    store = ParamStore()
    with pytest.raises(ParamError, match=r"unknown parameter 'SAC_GAMA'; close matches: SAC_GAMMA"):
        store.set("SAC_GAMA", 1.0)
    with pytest.raises(ParamError, match=r"close matches: .*SAC_KP"):
        store.get("sac_kp")
    with pytest.raises(ParamError, match="see docs/parameters.md"):
        store.get("ZZZZZZ")


def test_index_order_is_table_order() -> None:
    store = ParamStore()
    for i, p in enumerate(PARAMS):
        assert store.index_of(p.name) == i
        entry = store.by_index(i)
        assert entry.definition is p and entry.value == p.default
    with pytest.raises(ParamError, match=r"index 999 is out of range; accepted: 0 \.\. "):
        store.by_index(999)
    with pytest.raises(ParamError, match="unknown parameter"):
        store.index_of("NOPE_X")


def test_list_and_as_dict_show_current_values() -> None:
    store = ParamStore()
    store.set("SAC_K0", 60.0)
    assert [e.definition.name for e in store.list()] == [p.name for p in PARAMS]
    assert dict((e.definition.name, e.value) for e in store.list()) == store.as_dict()
    assert store.as_dict()["SAC_K0"] == 60.0
    snapshot = store.as_dict()
    snapshot["SAC_K0"] = 1.0
    assert store.get("SAC_K0") == 60.0  # a copy


def test_observers_see_changes_only() -> None:
    store = ParamStore()
    seen: list[tuple[str, object, object]] = []
    unsubscribe = store.subscribe(lambda n, old, new: seen.append((n, old, new)))
    store.set("SAC_KP", 6.0)
    store.set("SAC_KP", 6.0)  # no change, no call
    with pytest.raises(ParamError):
        store.set("SAC_KP", -6.0)
    store.apply_overrides({"PID_KD": 1.0, "CTL_CLAMP": 1})
    assert seen == [("SAC_KP", 5.0, 6.0), ("PID_KD", 0.5, 1.0), ("CTL_CLAMP", 0, 1)]
    unsubscribe()
    store.set("SAC_KP", 7.0)
    assert len(seen) == 3


def test_observer_may_read_the_store() -> None:
    store = ParamStore()
    values = []
    store.subscribe(lambda n, old, new: values.append(store.get(n)))
    store.set("HGT_KP", 3.0)
    assert values == [3.0]


def test_apply_overrides_is_all_or_nothing() -> None:
    store = ParamStore()
    with pytest.raises(ParamError, match=r"^scenario nominal: key 'SAC_K0': SAC_K0: -1 is out of range"):
        store.apply_overrides({"SAC_KP": 9.0, "SAC_K0": -1}, source="scenario nominal")
    assert store.get("SAC_KP") == 5.0
    assert store.apply_overrides({"SAC_KP": 9.0, "CTL_TRIM0": 6.4249}) == {"SAC_KP": 9.0, "CTL_TRIM0": 6.4249}
    assert store.get("CTL_TRIM0") == 6.4249


def test_concurrent_setters_leave_a_consistent_store() -> None:
    store = ParamStore()
    errors: list[BaseException] = []

    def writer(name: str, base: float) -> None:
        try:
            for i in range(40):
                store.set(name, base + i)
                assert store.get("SAC_KP") >= 0.0
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(n, b)) for n, b in
               (("SAC_KP", 1.0), ("SAC_KI", 2.0), ("PID_KP", 3.0), ("HGT_KP", 4.0))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert (store.get("SAC_KP"), store.get("SAC_KI"), store.get("PID_KP"), store.get("HGT_KP")) == (
        40.0, 41.0, 42.0, 43.0)

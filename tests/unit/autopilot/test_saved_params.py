"""Saved parameters: operator changes over the scenario's values, the earlier whole-table files, entries
set aside with their reason, and the saver that keeps the control loop off the disk."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from autopilot.params import PARAMS, ParamError, ParamStore
from autopilot.params.binding import bind
from autopilot.params.saved import FORMAT, ParamSaver, rejected_path, set_aside, start_values

pytestmark = pytest.mark.unit

HOVER = {"HGT_HOLD_EN": 1, "VEL_HOLD_EN": 1, "SAC_DEADZONE": 0.02}


def check(values: dict) -> None:
    bind(values, rate_hz=1000.0, delay_samples=1)


def saved(path: Path, changes: dict) -> Path:
    path.write_text(json.dumps({"format": FORMAT, "changes": changes}), encoding="utf-8")
    return path


def test_layers_scenario_then_saved_then_session(tmp_path: Path) -> None:
    path = saved(tmp_path / "params.json", {"SAC_DEADZONE": 0.05, "SAC_GAMMA": 700.0})
    st = start_values(HOVER, path, {"SAC_GAMMA": 500.0}, check)
    assert st.values["SAC_DEADZONE"] == 0.05  # an operator change wins over the scenario
    assert st.values["SAC_GAMMA"] == 500.0  # the session wins over the saved value, for this session only
    assert st.changes == {"SAC_DEADZONE": 0.05, "SAC_GAMMA": 700.0}  # the operator's change is kept
    assert st.base["SAC_DEADZONE"] == 0.02 and not st.rejected


def test_no_file_starts_on_the_scenario(tmp_path: Path) -> None:
    st = start_values(HOVER, tmp_path / "none.json", {}, check)
    assert st.values["HGT_HOLD_EN"] == 1 and st.changes == {} and not st.rejected


def test_whole_table_file_is_read_as_the_changes_from_the_defaults(tmp_path: Path) -> None:
    table = {p.name: p.default for p in PARAMS}
    table.update(SAC_GAMMA=800.0, SAC_DEADZONE=0.02, HGT_HOLD_EN=1)
    table["CTL_RATE_HZ"] = 1000.0  # a retired parameter the earlier files all hold
    path = tmp_path / "params.json"
    path.write_text(json.dumps(table), encoding="utf-8")
    st = start_values({}, path, {}, check)
    assert st.converted
    assert st.changes == {"SAC_GAMMA": 800.0, "SAC_DEADZONE": 0.02, "HGT_HOLD_EN": 1}
    assert [r.name for r in st.rejected] == ["CTL_RATE_HZ"] and "retired" in st.rejected[0].reason


def test_bad_entries_are_set_aside_with_the_reason_and_the_rest_loads(tmp_path: Path) -> None:
    path = saved(tmp_path / "params.json", {"SAC_GAMMA": 700.0, "NO_SUCH": 1, "SAC_SIGMA": 1e9,
                                            "SAC_KP": 0.0, "FS_ACTION": 1.5, "PID_KD": 0.7})
    st = start_values({}, path, {}, check)
    assert st.changes == {"SAC_GAMMA": 700.0, "PID_KD": 0.7}
    reasons = {r.name: r.reason for r in st.rejected}
    assert set(reasons) == {"NO_SUCH", "SAC_SIGMA", "SAC_KP", "FS_ACTION"}
    assert "unknown parameter" in reasons["NO_SUCH"]
    assert "out of range" in reasons["SAC_SIGMA"]
    assert "bound of the adaptive gain" in reasons["SAC_KP"]  # legal alone, but it does not bind
    assert "whole number" in reasons["FS_ACTION"]
    aside = set_aside(path, st.rejected)
    records = json.loads(aside.read_text())
    assert {r["name"] for r in records} == set(reasons) and all(r["reason"] for r in records)
    set_aside(path, st.rejected[:1])  # a later start appends
    assert len(json.loads(aside.read_text())) == len(reasons) + 1


def test_entries_that_bind_only_together_are_taken_in_file_order(tmp_path: Path) -> None:
    # SAC_KP = 0 binds once an explicit bound is saved before it; alone it would not
    path = saved(tmp_path / "params.json", {"SAC_K_MAX": 100.0, "SAC_KP": 0.0})
    st = start_values({}, path, {}, check)
    assert st.changes == {"SAC_K_MAX": 100.0, "SAC_KP": 0.0} and not st.rejected


@pytest.mark.parametrize("text, why", [("{not json", "not valid JSON"), ("[1, 2]", "a JSON list"),
                                       (json.dumps({"format": "other/9", "changes": {}}), "format 'other/9'"),
                                       (json.dumps({"format": FORMAT, "changes": [1]}), "'changes' is a list")])
def test_an_unusable_file_is_moved_aside_whole(tmp_path: Path, text: str, why: str) -> None:
    path = tmp_path / "params.json"
    path.write_text(text, encoding="utf-8")
    st = start_values(HOVER, path, {}, check)
    assert st.changes == {} and len(st.rejected) == 1 and st.rejected[0].name is None
    assert why in st.rejected[0].reason
    set_aside(path, st.rejected)
    assert json.loads(rejected_path(path).read_text())[0]["file"] == text  # nothing is lost


def test_a_session_or_scenario_that_does_not_bind_refuses_the_start(tmp_path: Path) -> None:
    with pytest.raises(ParamError, match="do not bind"):
        start_values({}, None, {"SAC_KP": 0.0}, check)
    with pytest.raises(ParamError, match="out of range"):
        start_values({"SAC_GAMMA": -1.0}, None, {}, check)


def test_saver_writes_operator_changes_only_and_a_change_back_is_none(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    st = start_values(HOVER, None, {"PID_KP": 9.0}, check)
    store = ParamStore()
    store.apply_overrides(st.values)
    saver = ParamSaver(path, st, say=lambda s: None)
    saver.attach(store)
    store.set("SAC_DEADZONE", 0.04)
    store.set("SAC_GAMMA", 600.0)
    store.set("SAC_GAMMA", 1000.0)  # back to the scenario's (the declared default): no change
    saver.close()
    on_disk = json.loads(path.read_text())
    assert on_disk == {"format": FORMAT, "changes": {"SAC_DEADZONE": 0.04}}  # not the session's PID_KP
    again = start_values(HOVER, path, {}, check)
    assert again.values["SAC_DEADZONE"] == 0.04 and again.values["PID_KP"] == 5.0
    assert sorted(os.listdir(tmp_path)) == ["params.json"]  # no temporary files left


def test_a_failed_write_keeps_the_old_file_and_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = saved(tmp_path / "params.json", {"SAC_KP": 6.0})
    before = path.read_text()
    said: list[str] = []
    st = start_values({}, path, {}, check)
    saver = ParamSaver(path, st, say=said.append)

    def failing_replace(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    saver.on_change("SAC_KP", 6.0, 7.0)
    saver.close()
    assert path.read_text() == before and saver.errors >= 1
    assert any("disk full" in s for s in said)

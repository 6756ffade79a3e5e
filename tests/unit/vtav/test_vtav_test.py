"""``vtav test`` without processes: which files and runs it finds, how runs become verdicts (a pass rate over
seeds, a seed-free case run once), the exit codes, the table, and the JUnit XML as a JUnit parser reads it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plumbing import arguments
from plumbing.scenarios import available, scenario_dir
from vtav.testing import cases, report
from vtav.testing.cli import parser

pytestmark = pytest.mark.unit
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
QUICK = """
[expect]
estimators = ["truth", "imu"]
outcome = "settled"
[expect.sac]
claim = "fast"
settling_time_s = { max = 0.6 }
[expect.pid]
pass_rate = { min = 0.5 }
settling_time_s = { max = 4.0 }
"""


def user_folder(tmp_path: Path, expect: str = QUICK, name: str = "quick") -> Path:
    text = (scenario_dir() / "nominal.toml").read_text().split("\n# What `vtav test` checks")[0]
    (tmp_path / f"{name}.toml").write_text(text + expect)
    (tmp_path / "plain.toml").write_text(text)  # no [expect]: skipped
    return tmp_path


def test_every_shipped_scenario_loads_and_those_flying_until_stopped_have_no_expect():
    found = cases.find([])
    assert not found.refused
    assert {p.stem for p in found.skipped} >= {"hover", "ground-start"}
    assert len(found.scenarios) + len(found.skipped) == len(available())
    claims = {c.claim for s in found.scenarios for c in s.cases}
    assert all(claims) and any(c.startswith("Figs. 5-6") for c in claims)


def test_runs_are_cases_times_seeds_and_a_seed_free_case_runs_once(tmp_path):
    found = cases.find([str(user_folder(tmp_path))])
    assert [p.name for p in found.skipped] == ["plain.toml"]
    runs = cases.runs(found, controllers=(), estimators=(), seeds=(1, 2, 3), repeat=2, pattern=None)
    names = [r.name for r in runs]
    assert len(names) == len(set(names))  # unique under --repeat
    assert "quick[sac-truth-1]" in names and "quick[sac-truth-1-r1]" in names
    assert not any(n.startswith("quick[sac-truth-2") for n in names)  # truth, no link faults: seed-free
    assert sum(n.startswith("quick[pid-imu-") for n in names) == 3 * 2
    assert len({r.point.key for r in runs}) == len(runs)
    only = cases.runs(found, controllers=("pid",), estimators=("imu",), seeds=(1,), repeat=1, pattern=None)
    assert [r.name for r in only] == ["quick[pid-imu-1]"]
    assert [r.name for r in cases.runs(found, controllers=(), estimators=(), seeds=(1,), repeat=1,
                                       pattern="quick[sac-*")] == ["quick[sac-truth-1]", "quick[sac-imu-1]"]
    assert cases.runs(found, controllers=(), estimators=(), seeds=(1,), repeat=1, pattern="nothing") == []


def fake_results(tmp_path: Path, rows: dict) -> tuple[cases.Found, list[cases.Result]]:
    found = cases.find([str(user_folder(tmp_path))])
    runs = cases.runs(found, controllers=(), estimators=(), seeds=(1, 2), repeat=1, pattern=None)
    out = []
    for r in runs:
        row = rows.get(r.name, {"outcome": "settled", "settling_time_s": 0.3})
        out.append(cases.judge(r, {"error": None, **row}))
    return found, out


def test_verdicts_exit_codes_and_pass_rates(tmp_path):
    found, res = fake_results(tmp_path, {})
    assert report.exit_code(res) == 0
    found, res = fake_results(tmp_path, {"quick[pid-imu-2]": {"outcome": "settled", "settling_time_s": 9.0}})
    assert report.exit_code(res) == 0  # 1 of 2 seeds, at least 0.5 asked
    v = next(v for v in report.verdicts(res) if v.name == "quick[pid-imu]")
    assert v.rate == 0.5 and v.failed_seeds == [2] and v.met
    found, res = fake_results(tmp_path, {"quick[sac-imu-2]": {"outcome": "diverged", "settling_time_s": None}})
    assert report.exit_code(res) == 1
    text = report.table(found, res, False)
    assert "FAIL   quick[sac-imu]" in text and "failed seeds: 2" in text and "claim: fast" in text
    assert "SKIP   plain" in text and "does not depend on the seed" in text
    found, res = fake_results(tmp_path, {"quick[sac-imu-2]": {"error": "the simulator crashed"}})
    assert report.exit_code(res) == 3


def test_the_junit_report_reads_back_with_a_junit_parser(tmp_path):
    junitparser = pytest.importorskip("junitparser")
    (tmp_path / "s").mkdir()
    found, res = fake_results(tmp_path / "s", {
        "quick[sac-imu-2]": {"outcome": "diverged", "settling_time_s": None},
        "quick[pid-truth-1]": {"error": "the autopilot exited with code 6 (simulator silent)"}})
    xml = tmp_path / "out" / "junit.xml"
    report.write_junit(xml, report.junit(found, res, {"seeds": "1,2"}))
    doc = junitparser.JUnitXml.fromfile(str(xml))
    suites = {s.name: s for s in doc}
    assert set(suites) == {"quick", "plain"}
    tcs = {tc.name: tc for tc in suites["quick"]}
    assert len(tcs) == len(res) + 1  # a testcase per run, and the pid case's pass rate
    failure = tcs["quick[sac-imu-2]"].result[0]
    assert isinstance(failure, junitparser.Failure)
    assert "outcome = 'settled': measured 'diverged'" in failure.message
    assert "settling_time_s <= 0.6: not measured" in failure.text
    assert isinstance(tcs["quick[pid-truth-1]"].result[0], junitparser.Error)
    assert tcs["quick[sac-truth-1]"].is_passed
    assert isinstance(next(iter(suites["plain"])).result[0], junitparser.Skipped)
    assert suites["quick"].failures == 1 and suites["quick"].errors == 1


def test_the_command_line_takes_its_numbers_by_the_project_types():
    a = parser().parse_args(["--seeds", "1-3,7", "--repeat", "2", "--workers", "1", "-k", "nominal", "x.toml"])
    assert a.seeds == (1, 2, 3, 7) and a.repeat == 2 and a.workers == 1 and a.paths == ["x.toml"]
    for bad in (["--repeat", "0"], ["--workers", "1.5"], ["--seeds", "3-1"], ["--workers", "1", "--scheduler", "x"]):
        with pytest.raises(SystemExit) as e:
            parser().parse_args(bad)
        assert e.value.code == 2


@settings(max_examples=EXAMPLES, deadline=None)
@given(seeds=st.lists(st.integers(0, arguments.SEED_MAX), min_size=1, max_size=5))
def test_a_seed_list_reads_back(seeds):
    assert arguments.seeds(",".join(map(str, seeds))) == tuple(dict.fromkeys(seeds))


def test_seed_ranges():
    assert arguments.seeds("1-4,9") == (1, 2, 3, 4, 9)
    for bad in ("4-1", "x", "", "1.5", "-2", f"0-{arguments.SEEDS_MAX}"):
        with pytest.raises(Exception, match="accepted: seeds"):
            arguments.seeds(bad)


def test_shipped_names_and_folders_resolve(tmp_path):
    assert cases.scenario_files(["nominal"]) == [scenario_dir() / "nominal.toml"]
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a.toml").write_text("")
    assert cases.scenario_files([str(tmp_path)]) == [tmp_path / "sub" / "a.toml"]
    assert Path(cases.scenario_files([])[0]).parent == scenario_dir()


def test_the_ci_jobs_in_the_docs_are_yaml_whose_vtav_test_line_parses():
    yaml = pytest.importorskip("yaml")
    text = (Path(__file__).parents[3] / "docs" / "testing.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```yaml\n")[1:]]
    assert len(blocks) == 2
    github, gitlab = (yaml.safe_load(b) for b in blocks)
    steps = [s.get("run", "") for s in github["jobs"]["vtav-test"]["steps"]]
    lines = {"github": [s for s in steps if s], "gitlab": gitlab["vtav-test"]["script"]}
    assert gitlab["vtav-test"]["artifacts"]["reports"]["junit"] == "reports/vtav.xml"
    for ci, cmds in lines.items():
        assert any("pip install" in c for c in cmds), ci
        (test,) = [c for c in cmds if c.startswith("vtav test")]
        a = parser().parse_args(test.split()[2:])
        assert a.junit == "reports/vtav.xml" and a.artifacts == "failed-runs" and a.paths == ["scenarios"], ci

"""``vtav test`` through the real processes on the sweep engine: a folder of two user scenarios (the nominal
case cut short), one meeting its expectations over two seeds and one failing on purpose, gives exit 1, a JUnit
file a JUnit parser reads (a testcase per run and the pass rate, the failure naming the condition and the value
measured) and the failing run's artifacts only; the failing one on a Dask cluster started here gives the same
verdict, and a run that cannot run (a control rate the autopilot refuses) is exit 3 and a JUnit <error>; a bad
[expect] is refused with exit 2 before anything runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from plumbing.scenarios import scenario_dir
from tests.sitl.dask_cluster import dask_cluster

pytestmark = pytest.mark.sitl
TIMEOUT_S = 300.0


def nominal(hold_s: float, duration_s: float, estimator: str, rate_hz: int = 1000) -> str:
    text = (scenario_dir() / "nominal.toml").read_text().split("\n# What `vtav test` checks")[0]
    text = text.replace("sensor_rate_hz = 1000", f"sensor_rate_hz = {rate_hz}")
    text = text.replace("hold_s = 2.0", f"hold_s = {hold_s}").replace(
        "duration_s = { sac = 10.0, pid = 10.0 }", f"duration_s = {{ sac = {duration_s}, pid = {duration_s} }}")
    return text.replace('estimator = "truth"', f'estimator = "{estimator}"')


PASSING = nominal(1.0, 1.0, "imu") + """
[expect]
claim = "the nominal case's first second"
pass_rate = { min = 1.0 }
max_tilt_rad = { max = 0.3 }
"gain_max.roll" = { min = 1.0 }
failsafe_trips = 0
"""
FAILING = nominal(0.2, 0.7, "truth") + """
[expect]
max_tilt_rad = { max = 1.0 }
settling_time_s = { max = 0.1 }     # measured 0.27 s: fails on purpose
"""
UNRUNNABLE = nominal(0.2, 0.5, "truth", rate_hz=20) + """
[expect]
outcome = "settled"
"""


def vtav_test(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vtav.cli", "test", *args], capture_output=True, text=True,
                          timeout=TIMEOUT_S)


def two_scenarios(folder: Path) -> Path:
    folder.mkdir(parents=True)
    (folder / "first-second.toml").write_text(PASSING)
    (folder / "too-fast.toml").write_text(FAILING)
    return folder


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The two scenarios on a local cluster of one worker: the folder, the JUnit file, the artifacts, the result."""
    tmp = tmp_path_factory.mktemp("local")
    folder = two_scenarios(tmp / "scenarios")
    xml, art = tmp / "report" / "junit.xml", tmp / "artifacts"
    r = vtav_test(str(folder), "--seeds", "1-2", "--workers", "1", "--junit", str(xml), "--artifacts", str(art))
    return folder, xml, art, r


def verdicts(xml: Path) -> dict[str, str]:
    """testcase name -> passed, failure (with its text) or error."""
    import junitparser

    out = {}
    for suite in junitparser.JUnitXml.fromfile(str(xml)):
        for tc in suite:
            res = tc.result
            out[tc.name] = "passed" if not res else f"{type(res[0]).__name__}: {res[0].text or ''}"
    return out


def test_a_passing_and_a_failing_scenario(local):
    junitparser = pytest.importorskip("junitparser")
    folder, xml, art, r = local
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAIL   too-fast[sac-truth]" in r.stdout and "PASS   first-second[sac-imu]" in r.stdout
    assert "pass rate 2/2 = 1.00" in r.stdout and "does not depend on the seed" in r.stdout
    assert "claim: the nominal case's first second" in r.stdout
    doc = junitparser.JUnitXml.fromfile(str(xml))
    suites = {s.name: s for s in doc}
    assert set(suites) == {"first-second", "too-fast"}
    names = sorted(tc.name for tc in suites["first-second"])
    assert names == ["first-second[sac-imu-1]", "first-second[sac-imu-2]", "first-second[sac-imu] pass_rate"]
    assert all(tc.is_passed for tc in suites["first-second"])
    (failing,) = list(suites["too-fast"])
    assert failing.name == "too-fast[sac-truth-1]"
    failure = failing.result[0]
    assert isinstance(failure, junitparser.Failure)
    assert failure.text.startswith("settling_time_s <= 0.1: measured 0.2")  # 0.267 s
    assert "max_tilt_rad" not in failure.text  # met
    kept = sorted(p.name for p in art.iterdir())
    assert kept == ["too-fast-sac-truth-1"]
    files = {p.name for p in (art / kept[0]).iterdir()}
    assert {"metrics.json", "simulator.parquet", "autopilot.parquet", "simulator.log", "autopilot.log",
            "too-fast.png", "too-fast.toml"} <= files


def test_a_bad_expect_is_refused_with_exit_2_and_its_key(tmp_path):
    (tmp_path / "bad.toml").write_text(FAILING.replace("settling_time_s = {", "setling_time_s = {"))
    r = vtav_test(str(tmp_path), "--workers", "1")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "expect.setling_time_s" in r.stderr and "did you mean 'settling_time_s'?" in r.stderr
    assert str(tmp_path / "bad.toml") in r.stderr
    hover = (scenario_dir() / "hover.toml").read_text() + '\n[expect]\noutcome = "settled"\n'
    (tmp_path / "bad.toml").write_text(hover)
    r = vtav_test(str(tmp_path / "bad.toml"))
    assert r.returncode == 2 and "flies until stopped" in r.stderr, r.stderr


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A Dask scheduler and one one-thread worker on loopback."""
    with dask_cluster(tmp_path_factory.mktemp("dask"), 1) as address:
        yield address


def test_a_dask_cluster_gives_the_same_verdicts_and_a_run_that_cannot_run_is_an_error(local, cluster, tmp_path):
    pytest.importorskip("junitparser")
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "too-fast.toml").write_text(FAILING)  # the failing one: its verdict says the most
    (folder / "slow-loop.toml").write_text(UNRUNNABLE)
    xml = tmp_path / "junit.xml"
    r = vtav_test(str(folder), "--seeds", "1-2", "--scheduler", cluster, "--junit", str(xml))
    assert r.returncode == 3, r.stdout + r.stderr  # could not run wins over not met: the verdict is incomplete
    here, there = verdicts(xml), verdicts(local[1])
    assert here.pop("slow-loop[sac-truth-1]").startswith("Error: ")
    assert here == {k: v for k, v in there.items() if k.startswith("too-fast")}
    assert here["too-fast[sac-truth-1]"].startswith("Failure: settling_time_s <= 0.1: measured 0.2")
    assert "ERROR  slow-loop[sac-truth]" in r.stdout and "could not run" in r.stdout


def ci_jobs() -> dict[str, dict]:
    """The two CI jobs of docs/testing.md, read from its YAML blocks as a CI system would: name -> job."""
    import re

    import yaml

    text = (Path(__file__).resolve().parents[2] / "docs" / "testing.md").read_text()
    docs = [yaml.safe_load(b) for b in re.findall(r"```yaml\n(.*?)```", text, flags=re.S)]
    github = next(d for d in docs if "jobs" in d)
    gitlab = next(d for d in docs if "vtav-test" in d)
    return {"github": github["jobs"]["vtav-test"], "gitlab": gitlab["vtav-test"]}


def offline_install(venv: Path) -> Path:
    """What the jobs' pip line does, offline: a fresh virtual environment that sees this one's packages (a
    .pth file: the dependencies are those already installed here) and the stack installed into it from the
    working tree with ``pip install --no-deps`` (a real install, not an editable one: the package's data, the
    shipped scenarios, must be in it). Returns its bin/."""
    import site
    import sysconfig

    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    purelib = Path(subprocess.run([str(venv / "bin" / "python"), "-c", "import sysconfig; "
                                   "print(sysconfig.get_paths()['purelib'])"], capture_output=True, text=True,
                                  check=True).stdout.strip())
    ours = [p for p in {sysconfig.get_paths()["purelib"], *site.getsitepackages()} if Path(p).is_dir()]
    (purelib / "zz-the-test-environment.pth").write_text("\n".join(sorted(ours)) + "\n")
    # (this environment's pip and build backend, setuptools, do the install into the new one)
    src = venv.parent / "source"  # built from a copy: a build leaves its build/ and egg-info where it ran
    shutil.copytree(root, src, ignore=shutil.ignore_patterns(".venv", ".git", "runs", "build", "*.egg-info",
                                                             "__pycache__", ".pytest_cache", ".hypothesis"))
    p = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--quiet",
                        "--no-deps", "--no-build-isolation", "--no-index", str(src)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return venv / "bin"


def test_the_ci_jobs_of_the_docs_run_as_written(tmp_path):
    """The GitHub Actions job's commands, taken from docs/testing.md, run on a team's folder of two scenarios
    (one failing on purpose) with the stack installed offline: exit 1, the JUnit report where the job's
    report step looks for it, the failing run's artifacts where its upload step looks; the GitLab job runs the
    same commands and collects the same paths."""
    junitparser = pytest.importorskip("junitparser")
    jobs = ci_jobs()
    steps = jobs["github"]["steps"]
    commands = [s["run"] for s in steps if "run" in s]
    assert commands == jobs["gitlab"]["script"], "the two jobs run the same commands"
    install, test = commands
    assert install.startswith("python -m pip install ") and test.startswith("vtav test scenarios ")
    bin_dir = offline_install(tmp_path / "ci-venv")
    work = tmp_path / "checkout"
    two_scenarios(work / "scenarios")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bin_dir}:{env.get('PATH', '')}"
    r = subprocess.run(test, shell=True, cwd=work, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert r.returncode == 1, r.stdout + r.stderr  # the job fails: one expectation is not met
    upload = next(s for s in steps if s.get("uses", "").startswith("actions/upload-artifact"))["with"]["path"]
    report = next(s for s in steps if "junit-report" in s.get("uses", ""))["with"]["report_paths"]
    assert jobs["gitlab"]["artifacts"]["reports"]["junit"] == report
    assert jobs["gitlab"]["artifacts"]["paths"] == [upload + "/"]
    doc = junitparser.JUnitXml.fromfile(str(work / report))
    cases = {tc.name: tc for suite in doc for tc in suite}
    assert sum(1 for n in cases if n.startswith("first-second[sac-imu-")) == 5  # --seeds 1-5
    assert all(cases[f"first-second[sac-imu-{k}]"].is_passed for k in range(1, 6))
    assert cases["too-fast[sac-truth-1]"].result[0].text.startswith("settling_time_s <= 0.1: measured")
    assert sorted(p.name for p in (work / upload).iterdir()) == ["too-fast-sac-truth-1"]
    # what ran is the stack installed in the job's environment, not this working tree
    where = subprocess.run([str(bin_dir / "python"), "-c", "import simulator, vtav; print(simulator.__file__, "
                            "vtav.__file__)"], cwd=work, env=env, capture_output=True, text=True, check=True).stdout
    assert all(f.startswith(str(tmp_path / "ci-venv")) for f in where.split()), where

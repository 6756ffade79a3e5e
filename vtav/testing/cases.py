"""The cases of ``vtav test``: every scenario file with an ``[expect]`` under the paths given, times its
controllers, its estimators and the seeds, each run in lockstep through the real processes as a task of the
sweep engine (Dask: a LocalCluster, or a running cluster at ``--scheduler``), judged against its expectations.
A failing run's logs, metrics and figure are kept in the artifacts folder; a passing run's are deleted."""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from plumbing.scenarios import scenario_dir
from plumbing.schema import ConfigError
from vtav.runner.run import load_scenario
from vtav.sweep.points import Point, project_version
from vtav.sweep.spec import DEFAULT_TIMEOUT_S
from vtav.testing.expect import Case

STAGING = ".runs"  # the artifacts folder's sub-folder (and the pid) where runs land before they are judged


@dataclass(frozen=True)
class Scenario:
    """A scenario file with expectations, and whether its runs depend on the seed."""

    path: Path
    name: str
    text: str
    cases: tuple[Case, ...]
    durations: dict
    seeded_link: bool  # link faults on: a seed changes even a truth-estimator run


@dataclass
class Found:
    scenarios: list[Scenario] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)  # files without an [expect]
    refused: list[ConfigError | OSError] = field(default_factory=list)


def scenario_files(paths: list[str]) -> list[Path]:
    """The ``.toml`` files named, or under the folders named (the shipped scenarios when none is)."""
    if not paths:
        return sorted(scenario_dir().glob("*.toml"))
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(p.rglob("*.toml")))
        elif p.exists() or p.suffix == ".toml":
            out.append(p)
        else:
            out.append(scenario_dir() / f"{p}.toml")  # a shipped scenario by its name
    return list(dict.fromkeys(out))


def find(paths: list[str]) -> Found:
    """Every file read and checked (simulator, autopilot and [expect] sections alike); none is run here."""
    from vtav.runner.run import expectations

    found = Found()
    for path in scenario_files(paths):
        try:
            path, sim_cfg, ap_cfg, meta = load_scenario(str(path))
            exp = expectations(path, meta, sim_cfg, ap_cfg)
        except ConfigError as e:
            found.refused.append(e)
            continue
        except OSError as e:
            found.refused.append(ConfigError(str(path), "<file>", "", f"a readable scenario file ({e})"))
            continue
        if exp is None:
            found.skipped.append(path)
            continue
        durations = {c.controller: sim_cfg.duration_for(c.controller) for c in exp.cases}
        found.scenarios.append(Scenario(path, path.stem, path.read_text(), exp.cases, durations,
                                        sim_cfg.link.active))
    return found


@dataclass(frozen=True)
class Run:
    """One run of a case: its scenario, its case, its seed and repeat, and the sweep engine's point."""

    scenario: Scenario
    case: Case
    seed: int
    repeat: int
    point: Point
    seed_free: bool  # the run does not depend on its seed (truth estimator, no link faults)

    @property
    def name(self) -> str:
        """``scenario[controller-estimator-seed]`` (``-rN`` for the N-th repeat): the JUnit testcase's name."""
        rep = f"-r{self.repeat}" if self.repeat else ""
        return f"{self.scenario.name}[{self.case.controller}-{self.case.estimator}-{self.seed}{rep}]"

    @property
    def folder(self) -> str:
        """The artifacts' folder of the run: its name without brackets (``scenario-controller-estimator-seed``),
        which CI upload steps and shell globs take as it is."""
        return self.name.replace("[", "-").rstrip("]")


def runs(found: Found, *, controllers: tuple[str, ...] | None, estimators: tuple[str, ...] | None,
         seeds: tuple[int, ...], repeat: int, pattern: str | None) -> list[Run]:
    """The runs to make: each case (filtered by ``--controller``, ``--estimator``, ``-k``) x seeds x repeats. A
    case that does not depend on the seed runs with the first seed only."""
    version = project_version()
    out = []
    for sc in found.scenarios:
        for case in sc.cases:
            if controllers and case.controller not in controllers or estimators and case.estimator not in estimators:
                continue
            seed_free = case.estimator == "truth" and not sc.seeded_link
            for seed in seeds[:1] if seed_free else seeds:
                for rep in range(repeat):
                    duration = float(sc.durations[case.controller])
                    key = hashlib.sha256(json.dumps(
                        {"scenario": sc.text, "controller": case.controller, "estimator": case.estimator,
                         "seed": seed, "repeat": rep, "version": version}, sort_keys=True).encode()).hexdigest()[:32]
                    point = Point(key, "", {}, case.controller, case.estimator, seed, sc.name, sc.text, None,
                                  duration, None, max(DEFAULT_TIMEOUT_S, 20.0 * duration))
                    run = Run(sc, case, seed, rep, point, seed_free)
                    if pattern is None or _matches(pattern, run.name):
                        out.append(run)
    return out


def _matches(pattern: str, name: str) -> bool:
    """``-k``: a glob when it has ``*``, ``?`` or ``[`` (against the whole name), else a part of the name."""
    if any(c in pattern for c in "*?["):
        return fnmatch.fnmatchcase(name, pattern)
    return pattern in name


@dataclass
class Result:
    run: Run
    row: dict
    unmet: list[str]
    error: str | None  # the run could not run: why
    wall_s: float = 0.0
    artifacts: Path | None = None

    @property
    def passed(self) -> bool:
        return self.error is None and not self.unmet


def execute(todo: list[Run], *, workers: int | None, scheduler: str | None, artifacts: Path | None,
            fail_fast: bool, on_result=None) -> tuple[list[Result], bool]:
    """Run every run on Dask and judge it; returns the results (in the order of ``todo``) and whether it was
    cut short (``fail_fast`` after a failure, or Ctrl-C)."""
    from distributed import as_completed

    from vtav.sweep.engine import client_for, result_row
    from vtav.sweep.task import run_point

    staging = None
    if artifacts is not None:
        staging = artifacts.resolve() / f"{STAGING}-{os.getpid()}"  # its own: two invocations may share DIR
        staging.mkdir(parents=True, exist_ok=True)
    client, cluster = client_for(workers, scheduler)
    results: dict[str, Result] = {}
    cut = False
    t0 = time.monotonic()
    try:
        futures = {client.submit(run_point, r.point.task(), str(staging) if staging else None,
                                 key=f"vtav-test-{r.point.key}", pure=False): r for r in todo}
        done = as_completed(futures)
        for fut in done:
            r = futures.pop(fut)
            row = result_row(fut, r.point)
            res = judge(r, row)
            res.wall_s = float(row.get("wall_time_s") or time.monotonic() - t0)
            if staging is not None:
                res.artifacts = keep(res, staging, artifacts)
            results[r.point.key] = res
            if on_result:
                on_result(res)
            if fail_fast and not res.passed:
                cut = True
                break
    except KeyboardInterrupt:
        cut = True
    finally:
        for fut in futures:
            fut.cancel()
        client.close()
        if cluster is not None:
            cluster.close()
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    return [results[r.point.key] for r in todo if r.point.key in results], cut


def judge(r: Run, row: dict) -> Result:
    if row.get("error"):
        return Result(r, row, [], str(row["error"]))
    return Result(r, row, r.case.unmet(row), None)


def keep(res: Result, staging: Path, artifacts: Path) -> Path | None:
    """A failing (or unrunnable) run's folder as ``ARTIFACTS/FOLDER/`` (``Run.folder``): its logs, metrics.json,
    the scenario file and the run's figure; a passing run's folder is deleted."""
    src = staging / res.run.point.key
    if res.passed or not src.is_dir():
        shutil.rmtree(src, ignore_errors=True)
        return None
    dest = artifacts / res.run.folder
    shutil.rmtree(dest, ignore_errors=True)
    run_dir = src / "run"
    if run_dir.is_dir():
        shutil.move(str(run_dir), dest)
        for f in src.glob("*.toml"):
            shutil.move(str(f), dest / f.name)
    else:
        shutil.move(str(src), dest)
    shutil.rmtree(src, ignore_errors=True)
    if res.error is None:
        figure(dest, res.run)
    return dest


def figure(folder: Path, r: Run) -> Path | None:
    """The run's figure, as ``vtav scenario run`` draws it; None when its logs cannot be read."""
    try:
        from protocols.columnlog import read_log
        from vtav.runner.figures import plot_runs

        ap_res = json.loads((folder / "autopilot.json").read_text())
        trim = tuple(float(x) for x in ap_res.get("trim_rad_s", (0, 0, 0)))
        c, e = r.case.controller, r.case.estimator
        return plot_runs([(f"{r.scenario.name}: {c.upper()} ({e})", read_log(folder / "simulator"),
                           read_log(folder / "autopilot"), trim)], folder / f"{r.scenario.name}.png",
                         f"vtav test {r.name}")
    except (OSError, ValueError, KeyError) as e:
        (folder / "figure-error.txt").write_text(f"no figure: {type(e).__name__}: {e}\n")
        return None

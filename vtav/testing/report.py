"""What ``vtav test`` reports: the verdict of each case over its seeds (a pass rate where the case asks for one),
the table on the terminal (what was expected, what was measured, the claim a case checks), and the JUnit XML a
CI system reads (a testsuite per scenario file, a testcase per run, a ``<failure>`` per run that did not meet
its expectations, an ``<error>`` per run that could not run)."""

from __future__ import annotations

import socket
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from vtav.testing.cases import Found, Result
from vtav.testing.expect import measured


@dataclass
class Verdict:
    """A case (scenario, controller, estimator) over its runs."""

    results: list[Result]

    @property
    def first(self) -> Result:
        return self.results[0]

    @property
    def name(self) -> str:
        r = self.first.run
        return f"{r.scenario.name}[{r.case.controller}-{r.case.estimator}]"

    @property
    def judged(self) -> list[Result]:
        return [r for r in self.results if r.error is None]

    @property
    def rate(self) -> float | None:
        j = self.judged
        return sum(r.passed for r in j) / len(j) if j else None

    @property
    def failed_seeds(self) -> list[int]:
        return sorted({r.run.seed for r in self.judged if not r.passed})

    @property
    def errors(self) -> list[Result]:
        return [r for r in self.results if r.error is not None]

    @property
    def met(self) -> bool:
        """Every run passed; or, where the case asks for a pass rate, the rate of the runs that ran is met."""
        want = self.first.run.case.pass_rate
        if want is None:
            return all(r.passed for r in self.results)
        rate = self.rate
        return not self.errors and rate is not None and rate >= want

    def run_failed(self, res: Result) -> bool:
        """Whether a run is reported as a failure: any unmet run, unless its case's pass rate was met."""
        return bool(res.unmet) and (res.run.case.pass_rate is None or not self.met)


def verdicts(results: list[Result]) -> list[Verdict]:
    groups: dict[tuple, list[Result]] = {}
    for r in results:
        groups.setdefault((r.run.scenario.name, r.run.case.controller, r.run.case.estimator), []).append(r)
    return [Verdict(v) for v in groups.values()]


def exit_code(results: list[Result]) -> int:
    """0 every case met its expectations, 1 any did not, 3 a run could not run (over 1: the verdict is
    incomplete)."""
    vs = verdicts(results)
    if any(v.errors for v in vs):
        return 3
    return 0 if all(v.met for v in vs) else 1


def _fmt(v) -> str:
    if v is None:
        return "not measured"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, bool):
        return str(v).lower()
    return str(v)


def table(found: Found, results: list[Result], cut: bool) -> str:
    """The table on the terminal: a block per case, its conditions with what each run measured."""
    lines = []
    for p in found.skipped:
        lines.append(f"SKIP   {p.stem}: no [expect] ({p})")
    for v in verdicts(results):
        case = v.first.run.case
        seeds = [r.run.seed for r in v.results]
        head = "PASS " if v.met else ("ERROR" if v.errors else "FAIL ")
        rate = ""
        if v.first.run.seed_free:
            rate = "  (does not depend on the seed: run once)"
        elif len(v.results) > 1:
            ok = sum(r.passed for r in v.judged)
            want = f", at least {case.pass_rate:g} asked" if case.pass_rate is not None else ""
            failed = f"; failed seeds: {', '.join(map(str, v.failed_seeds))}" if v.failed_seeds else ""
            rate = f"  pass rate {ok}/{len(v.judged)} = {v.rate or 0:.2f}{want}{failed}"
        lines.append(f"{head}  {v.name}  seeds {_seeds(seeds)}{rate}")
        if case.claim:
            lines.append(f"         claim: {case.claim}")
        width = max(len(c.text()) for c in case.conditions)
        for c in case.conditions:
            vals = [_fmt(measured(r.row, c.metric)) for r in v.judged]
            bad = any(c.unmet(r.row) for r in v.judged)
            shown = ", ".join(dict.fromkeys(vals)) if len(vals) <= 3 else f"{vals[0]} .. ({len(vals)} runs)"
            shown = shown or "- (no run ran)"
            lines.append(f"         {'x' if bad else ' '} {c.text():{width}s}  measured {shown}")
        for r in v.errors:
            lines.append(f"         ! {r.run.name} could not run: {r.error.splitlines()[0]}")
        for r in v.results:
            if r.artifacts is not None:
                lines.append(f"         artifacts of {r.run.name}: {r.artifacts}")
    vs = verdicts(results)
    n_err = sum(bool(v.errors) for v in vs)
    n_fail = sum(not v.met and not v.errors for v in vs)
    lines.append(f"{len(vs)} cases ({len(results)} runs): {len(vs) - n_fail - n_err} met, {n_fail} not met, "
                 f"{n_err} could not run, {len(found.skipped)} files skipped" + ("; stopped early" if cut else ""))
    return "\n".join(lines)


def _seeds(seeds: list[int]) -> str:
    s = sorted(set(seeds))
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}-{s[-1]}"
    return ",".join(map(str, s))


def junit(found: Found, results: list[Result], settings: dict) -> ET.ElementTree:
    """The JUnit XML: a testsuite per scenario file, a testcase per run (``scenario[controller-estimator-seed]``),
    and per case asking for a pass rate a testcase ``scenario[controller-estimator] pass_rate`` of its own."""
    root = ET.Element("testsuites", name="vtav test")
    by_file: dict[str, list[Result]] = {}
    for r in results:
        by_file.setdefault(str(r.run.scenario.path), []).append(r)
    vs = {v.name: v for v in verdicts(results)}
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
    host = socket.gethostname()
    totals = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    for path, rs in by_file.items():
        sc = rs[0].run.scenario
        suite = ET.SubElement(root, "testsuite", name=sc.name, file=path, timestamp=stamp, hostname=host)
        props = ET.SubElement(suite, "properties")
        for k, val in settings.items():
            ET.SubElement(props, "property", name=k, value=str(val))
        counts = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
        t_sum = 0.0
        for r in rs:
            v = vs[f"{sc.name}[{r.run.case.controller}-{r.run.case.estimator}]"]
            tc = ET.SubElement(suite, "testcase", name=r.run.name, classname=f"vtav.{sc.name}", file=path,
                               time=f"{r.wall_s:.3f}")
            _case_props(tc, r)
            counts["tests"] += 1
            t_sum += r.wall_s
            if r.error is not None:
                counts["errors"] += 1
                ET.SubElement(tc, "error", message=r.error.splitlines()[0][:500], type="RunError").text = r.error
            elif v.run_failed(r):
                counts["failures"] += 1
                ET.SubElement(tc, "failure", message="; ".join(r.unmet)[:1000],
                              type="ExpectationNotMet").text = "\n".join(r.unmet)
            out = []
            if r.error is None and r.unmet and not v.run_failed(r):
                out.append("not met, within the case's pass rate: " + "; ".join(r.unmet))
            if r.artifacts is not None:
                out.append(f"[[ATTACHMENT|{r.artifacts}]]")
            if out:
                ET.SubElement(tc, "system-out").text = "\n".join(out)
        for v in vs.values():
            case = v.first.run.case
            if v.first.run.scenario.path != sc.path or case.pass_rate is None or v.first.run.seed_free:
                continue
            tc = ET.SubElement(suite, "testcase", name=f"{v.name} pass_rate", classname=f"vtav.{sc.name}", file=path,
                               time="0")
            counts["tests"] += 1
            text = (f"pass rate {v.rate or 0:.3f} of {len(v.judged)} runs, at least {case.pass_rate:g} asked; "
                    f"failed seeds: {', '.join(map(str, v.failed_seeds)) or 'none'}")
            if not v.met and not v.errors:
                counts["failures"] += 1
                ET.SubElement(tc, "failure", message=text, type="PassRateNotMet").text = text
            else:
                ET.SubElement(tc, "system-out").text = text
        suite.set("time", f"{t_sum:.3f}")
        for k, n in counts.items():
            suite.set(k, str(n))
            totals[k] += n
    for p in found.skipped:
        suite = ET.SubElement(root, "testsuite", name=p.stem, file=str(p), tests="1", failures="0", errors="0",
                              skipped="1", time="0", timestamp=stamp, hostname=host)
        tc = ET.SubElement(suite, "testcase", name=p.stem, classname=f"vtav.{p.stem}", file=str(p), time="0")
        ET.SubElement(tc, "skipped", message="the scenario has no [expect]")
        totals["tests"] += 1
        totals["skipped"] += 1
    for k, n in totals.items():
        root.set(k, str(n))
    ET.indent(root)
    return ET.ElementTree(root)


def _case_props(tc: ET.Element, r: Result) -> None:
    props = ET.SubElement(tc, "properties")
    case = r.run.case
    p = r.run.point
    for k, val in (("controller", case.controller), ("estimator", case.estimator), ("seed", r.run.seed),
                   ("repeat", r.run.repeat), ("duration_s", p.duration_s), ("timeout_s", p.timeout_s),
                   ("mode", "lockstep"), ("claim", case.claim), ("pass_rate", case.pass_rate),
                   ("expected", "; ".join(c.text() for c in case.conditions))):
        if val not in (None, ""):
            ET.SubElement(props, "property", name=k, value=str(val))


def write_junit(path: Path, tree: ET.ElementTree) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tree.write(path, encoding="utf-8", xml_declaration=True)

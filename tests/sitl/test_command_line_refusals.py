"""The command lines as a user types them, through the real entry points: a number no run would end with, or
that means nothing, is refused at once (exit 2, the flag, the value as typed, what is accepted) before any
process starts or any socket opens; never a run that does not end, never a traceback. Each command is bounded
by a timeout far above what a refusal takes."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]
LIMIT_S = 60.0  # a refusal takes the start of the interpreter; a run of nominal would take minutes


def vtav(*args: str, module: str = "vtav.cli") -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=LIMIT_S,
                       cwd=REPO, stdin=subprocess.DEVNULL)
    return p, time.monotonic() - t0


@pytest.mark.parametrize("argv, needles", [
    (("scenario", "run", "nominal", "--estimator", "truth", "--duration", "nan"),
     ("argument --duration: 'nan' is not finite", "accepted: seconds above 0")),
    (("scenario", "run", "nominal", "--duration", "-5"), ("argument --duration: '-5' is out of range",)),
    (("scenario", "run", "nominal", "--seed", "-1"), ("argument --seed: '-1'",)),
    (("scenario", "run", "nominal", "--rate", "0"), ("argument --rate: '0'", "from 1 to 20000")),
    (("sitl", "--duration", "-5", "--instance", "61"), ("argument --duration: '-5'", "or 0: until stopped")),
    (("sitl", "--duration", "nan", "--instance", "61"), ("argument --duration: 'nan'",)),
    (("gcs", "--timeout", "-1", "status"), ("argument --timeout: '-1'",)),
    (("gcs", "--timeout", "nan", "status"), ("argument --timeout: 'nan'",)),
    (("gcs", "param", "set", "SAC_GAMMA", "-inf"), ("'-inf' is not finite",)),
    (("gcs", "param", "set", "SAC_GAMMA", "1e400"), ("'1e400' is not finite",)),
    (("gcs", "watch", "--count", "0"), ("argument --count: '0'",)),
    (("sim", "--seed", "-1"), ("argument --seed: '-1'",)),
    (("autopilot", "--rate", "nan"), ("argument --rate: 'nan'",)),
])
def test_a_number_that_means_nothing_is_refused_at_once(argv, needles):
    p, took = vtav(*argv)
    assert p.returncode == 2, (argv, p.returncode, p.stdout[-2000:], p.stderr[-2000:])
    assert "Traceback" not in p.stderr and not p.stdout.strip(), p.stderr
    for n in needles:
        assert n in p.stderr, (argv, p.stderr)
    assert took < LIMIT_S


def test_both_processes_refuse_a_seed_numpy_would_not_take():
    for module in ("simulator", "autopilot"):
        args = ["--seed", "-1"] if module == "simulator" else ["--instance", "-1"]
        p, _ = vtav(*args, module=module)
        assert p.returncode == 2 and "Traceback" not in p.stderr and repr(args[1]) in p.stderr, p.stderr

"""`vtav sitl`, the main job: the full stack in real time, armed and hovering in place, ending by itself."""

import subprocess
import sys

import pytest

from protocols.channels import PHASE_FLIGHT
from protocols.columnlog import read_log

pytestmark = pytest.mark.sitl


def test_sitl_hovers_in_place_and_ends_by_itself(tmp_path):
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "sitl", "--duration", "6", "--instance", "37",
                        "--log-dir", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "armed" in p.stdout and "flight t=" in p.stdout
    sim = read_log(tmp_path / "simulator")
    fl = sim[sim["phase"] == PHASE_FLIGHT]
    assert fl["t_s"].iloc[-1] == pytest.approx(6.0, abs=0.01)
    assert (fl["z_m"] - 10.0).abs().max() < 0.5  # holds its height
    assert fl["tilt_acos_r33"].max() < 0.05  # and stays level
    assert (fl[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]] > 4.0).all().all()  # armed all along

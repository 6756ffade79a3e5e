"""Metrics of a scenario run, taken from the simulator's own state (paper's frame) and the autopilot's log."""

from __future__ import annotations

import math

import numpy as np

from protocols.channels import PHASE_FLIGHT
from protocols.kinds import ControllerKind, EstimatorMode, Kinematics, SimOutcome

SETTLE_RAD = 0.01
DIVERGED_TILT_RAD = 1.0
METRIC_KEYS = (
    "schema", "scenario", "controller", "estimator", "control_rate_hz", "sim_time_s", "wall_time_s", "outcome",
    "settling_time_s", "max_abs_roll_rad", "max_abs_pitch_rad", "final_abs_roll_rad", "final_abs_pitch_rad",
    "gain_max", "gain_final", "max_abs_rotor_delta", "saturation_fraction", "estimator_rms_error_rad",
    "cycles", "resends", "dropped_packets",
    "failsafe_trips", "max_tilt_rad", "time_beyond_tilt_s", "max_abs_height_error_m", "landed", "fixed_cost_s",
)
#: The tilts (rad, the angle of the body's z axis from the vertical) that ``time_beyond_tilt_s`` is measured at,
#: as its keys: ``time_beyond_tilt_s.0.1`` is the time after release spent beyond 0.1 rad.
TILT_MARKS_RAD = ("0.01", "0.03", "0.1", "0.3", "1.0")
#: The nested metrics and their keys (``gain_max.roll``): every other metric is one value.
NESTED = {"gain_max": ("roll", "pitch"), "gain_final": ("roll", "pitch"), "time_beyond_tilt_s": TILT_MARKS_RAD,
          "fixed_cost_s": ("start", "stepping", "stop")}
#: ``fixed_cost_s`` (wall clock, the runner's: ``vtav/runner/run.py``): ``start`` from the run asked for to the
#: simulator's first sensor datagram, ``stepping`` from there to the end of its loop, ``stop`` from there to the
#: metrics written (both processes ended, their logs read); what a run costs beyond its stepping.
#: Every field of ``metrics.json`` as a dotted name, in the file's order.
METRIC_FIELDS = tuple(
    name for k in METRIC_KEYS for name in ([f"{k}.{s}" for s in NESTED[k]] if k in NESTED else [k]))
LANDED_ON_GROUND = 1  # MAV_LANDED_STATE_ON_GROUND, as the autopilot logs its land detector's state


def settling_time(t: np.ndarray, roll: np.ndarray, pitch: np.ndarray, tol: float = SETTLE_RAD) -> float | None:
    """First time after which max(|roll|, |pitch|) < tol until the end; None if never."""
    m = np.maximum(np.abs(roll), np.abs(pitch))
    bad = np.nonzero(~(m < tol))[0]
    if len(bad) == 0:
        return float(t[0])
    last = bad[-1]
    if last + 1 >= len(t):
        return None
    return float(t[last + 1])


def compute(sim, ap, sim_res: dict, ap_res: dict, *, scenario: str, controller: str, estimator: str,
            rate_hz: float, kinematics: str, wall_time_s: float, trim: tuple) -> dict:
    """``sim``/``ap``: DataFrames of the simulator's and the autopilot's logs; ``*_res``: their JSON results."""
    fl = sim[sim["phase"] == PHASE_FLIGHT]
    t = fl["t_s"].to_numpy()
    roll = fl["roll_rad"].to_numpy()
    pitch = fl["pitch_rad"].to_numpy()
    apf = ap[(ap["phase"] == PHASE_FLIGHT) & (ap["t_s"] >= 0)] if ap is not None else None
    n = len(t)
    out: dict = {k: None for k in METRIC_KEYS}
    out.update(schema=1, scenario=scenario, controller=controller, estimator=estimator,
               control_rate_hz=rate_hz, wall_time_s=round(wall_time_s, 3))
    out["sim_time_s"] = float(t[-1]) if n else 0.0
    if n:
        finite = np.isfinite(roll) & np.isfinite(pitch)
        out["max_abs_roll_rad"] = float(np.nanmax(np.abs(roll)))
        out["max_abs_pitch_rad"] = float(np.nanmax(np.abs(pitch)))
        out["final_abs_roll_rad"] = float(abs(roll[-1]))
        out["final_abs_pitch_rad"] = float(abs(pitch[-1]))
        out["settling_time_s"] = settling_time(t, roll, pitch) if finite.all() else None
        out["saturation_fraction"] = float(fl["saturated"].mean())
        cmd = fl[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]].to_numpy() - np.asarray(trim)[None, :]
        out["max_abs_rotor_delta"] = float(np.nanmax(np.abs(cmd)))
    if controller == ControllerKind.SAC and apf is not None and len(apf):
        k_r, k_p = apf["k_roll"].to_numpy(), apf["k_pitch"].to_numpy()
        out["gain_max"] = {"roll": float(np.nanmax(k_r)), "pitch": float(np.nanmax(k_p))}
        out["gain_final"] = {"roll": float(k_r[-1]), "pitch": float(k_p[-1])}
    if estimator != EstimatorMode.TRUTH and apf is not None and len(apf) and n:
        out["estimator_rms_error_rad"] = estimator_rms(fl, apf, rate_hz)
    out["cycles"] = int(ap_res.get("loop", {}).get("cycles", 0)) if ap_res else 0
    out["resends"] = int(sim_res.get("resends", 0))
    out["dropped_packets"] = int(sim_res.get("link", {}).get("dropped", 0) + sim_res.get("nonfinite_controls", 0)
                                 + (ap_res.get("link", {}).get("dropped", 0) if ap_res else 0))
    out.update(added_metrics(fl, apf, ap_res))
    out["outcome"], out["diverged_reason"] = outcome(out, fl, sim_res, ap_res, kinematics, rate_hz)
    return out


def added_metrics(fl, apf, ap_res: dict) -> dict:
    """The failsafes that tripped, the largest tilt after release and the time beyond each of
    :data:`TILT_MARKS_RAD`, the largest error of the true height from the height held (None when the autopilot
    holds none) and whether the land detector says landed at the end (None without the autopilot's log)."""
    out: dict = {"failsafe_trips": int(ap_res["failsafe_trips"]) if ap_res and "failsafe_trips" in ap_res else None,
                 "max_tilt_rad": None, "time_beyond_tilt_s": None, "max_abs_height_error_m": None, "landed": None}
    if len(fl):
        tilt = fl["tilt_acos_r33"].to_numpy(dtype=float)
        t = fl["t_s"].to_numpy(dtype=float)
        dt = np.diff(t, append=t[-1])  # each sample stands for the time to the next one
        out["max_tilt_rad"] = float(np.nanmax(tilt)) if np.isfinite(tilt).any() else None
        out["time_beyond_tilt_s"] = {m: round(float(dt[~(tilt <= float(m))].sum()), 6) for m in TILT_MARKS_RAD}
    if apf is not None and len(apf):
        state = apf["landed_state"].iloc[-1]
        out["landed"] = bool(state == LANDED_ON_GROUND or str(state).lower() == "on_ground")
        ref = apf["ref_height_m"].to_numpy(dtype=float)
        if len(fl) and np.isfinite(ref).any():
            out["max_abs_height_error_m"] = height_error(fl, apf)
    return out


def height_error(fl, apf) -> float | None:
    """The largest |true height - height held| over the steps where the autopilot holds a height."""
    ts = np.rint(fl["t_s"].to_numpy() * 1e6).astype(np.int64)
    ta = np.rint(apf["t_s"].to_numpy() * 1e6).astype(np.int64)
    common, i_s, i_a = np.intersect1d(ts, ta, return_indices=True)
    if len(common) == 0:
        return None
    err = fl["z_m"].to_numpy(dtype=float)[i_s] - apf["ref_height_m"].to_numpy(dtype=float)[i_a]
    err = err[np.isfinite(err)]
    return float(np.max(np.abs(err))) if len(err) else None


def estimator_rms(fl, apf, rate_hz: float) -> float | None:
    """RMS attitude error of the estimator against the simulator's own state, matched step by step."""
    ks = np.rint(fl["t_s"].to_numpy() * rate_hz).astype(np.int64)
    ka = np.rint(apf["t_s"].to_numpy() * rate_hz).astype(np.int64)
    common, i_s, i_a = np.intersect1d(ks, ka, return_indices=True)
    if len(common) == 0:
        return None
    dr = apf["est_roll_rad"].to_numpy()[i_a] - fl["roll_rad"].to_numpy()[i_s]
    dp = apf["est_pitch_rad"].to_numpy()[i_a] - fl["pitch_rad"].to_numpy()[i_s]
    return float(math.sqrt(np.mean(dr * dr + dp * dp)))


def outcome(m: dict, fl, sim_res: dict, ap_res: dict, kinematics: str, rate_hz: float):
    """``settled``, ``not_settled`` or ``diverged`` (with the reason when diverged)."""
    if sim_res.get("outcome") == SimOutcome.ABORTED:
        return "diverged", sim_res.get("reason")
    if ap_res and str(ap_res.get("reason", "")).startswith("diverged"):
        return "diverged", ap_res["reason"]
    gm = m.get("gain_max")
    if gm and max(gm.values()) > 1e6:
        return "diverged", "K beyond 1e6"
    if len(fl) == 0:
        return "diverged", "no flight data"
    if kinematics == Kinematics.PAPER:
        tilt_end = max(m["final_abs_roll_rad"], m["final_abs_pitch_rad"])
        if not math.isfinite(tilt_end) or tilt_end > DIVERGED_TILT_RAD:
            return "diverged", f"tilt {tilt_end:.3g} rad at the end"
    else:
        last = fl[fl["t_s"] >= fl["t_s"].iloc[-1] - 1.0]
        tilt = float(last["tilt_acos_r33"].max())
        if tilt > DIVERGED_TILT_RAD:
            return "diverged", f"tilt {tilt:.3g} rad over the last second"
    if m["settling_time_s"] is not None:
        return "settled", None
    return "not_settled", None

"""Generates docs/parameters.md from the parameter table (``python -m autopilot.params.docs``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from autopilot.config import SCENARIO_PARAMS, toml_text
from autopilot.params.table import GROUPS, PARAMS, ParamDef
from protocols.param_values import format_number

#: Where ``main()`` writes the page: ``docs/parameters.md`` at the repository root.
DOCS_PATH = Path(__file__).resolve().parents[2] / "docs" / "parameters.md"

_DIGITS = 8

#: How values come to be in force, and what a change must pass; part of the generated page.
RULES = """
## Where the values come from

At start the values are assembled in layers, each over the one before:

1. the declared defaults (the table above);
2. the scenario's `[autopilot.params]`, and the scenario keys that choose a parameter's value (below);
3. the saved operator changes (`--params-file`; `vtav sitl` keeps them in `LOG_DIR/params.json`, docker
   compose in its `params` volume);
4. the session: `--param NAME=VALUE` (and `VTAV_PARAMS` in docker compose, which becomes `--param`), and
   `--controller` / `--estimator`. They apply to this session only and are never saved.

So a value an operator set at run time wins over the scenario's on the next start, and a `--param` wins
over both for the session it is given to.

## Scenario keys that are parameters

A few keys of a scenario's `[autopilot]` table choose the value of a parameter: one setting, two spellings.
Whichever the file writes, both are the same value in the scenario's layer: the key sets the parameter, a
parameter written alone in `[autopilot.params]` sets the key (to the first value listed for it), and a file
that writes both with different values is refused, naming both.

{scenario_keys}

## Failsafe actions

Each monitor trips within its documented time, says why in the log, the zenoh status and telemetry
(`failsafe`) and the MAVLink STATUSTEXT, and says so again when it recovers: the attitude and estimator
monitors once their condition has been clear for 1 s (no chatter at the edge of a limit), the limit-cycle
monitor 1 s after its last trip, the sensor timeout with the first new IMU sample. What the vehicle does while one
is tripped is `FS_ACTION`; the default, 3 (land), is what a vehicle in flight should do:

- **sensor timeout** (`sensor_timeout`): no new IMU data (a HIL_SENSOR without the IMU's bits in
  `fields_updated`; in real time also none at all) for `FS_SENS_TO`, in sensor time (and wall time in real
  time). No law can fly without the IMU: the trim speeds at `FS_DESC_THR` of the hover thrust, a blind
  descent. When the IMU returns, the law flies again and lands.
- **attitude limit** (`attitude`, `FS_ATT_EN`): roll or pitch beyond `FS_ATT_MAX`, at the first step beyond.
  The law flies level and lands (`flight_mode` land); without the height hold, nothing measures the
  descent: the rotors at `FS_DESC_THR` of hover thrust until ground contact, then cut as in a landing.
- **estimator** (`estimator`, `FS_EST_EN`): the EKF's largest normalised innovation beyond `FS_EST_MAX` at
  an update, or a non-finite estimate: as the attitude limit.
- **limit cycle** (`saturation`, `FS_SAT_EN`; on in the interactive scenarios `hover` and `ground-start`,
  off for the paper's runs and the campaigns, which map the law itself): the law's rotor commands saturated
  (a rotor at or below 0, or one at or beyond `VEH_OMEGA_MAX` while another is not) in more than half of a
  running share with time constant `FS_SAT_TIME` (0.3 s); all rotors at full speed, a vehicle recovering
  from a fall, is not a limit cycle. The adaptive gain's bound is set for a loop delay (none in lockstep,
  two samples in real time); a loop slower than that (a command delay, a host that holds the autopilot up)
  at the bound chatters between the rotors' limits with the tilt small, and its mean thrust climbs: a
  vehicle rose 140 m in 8 s so before this monitor. Each trip halves the bound of both SAC axes (K is
  clipped to it, the rest of the law's state kept), until the next arming or takeoff (160 -> 80 -> 40
  ended a limit cycle at 12 ms of delay within 1.5 s), and the vehicle lands as for the attitude limit.

## The bound of K in flight

The bound in force on both SAC axes is the lowest of three: the binding's (`SAC_K_MAX`, or
`SAC_KMAX_MRG` times the discrete stability limit at the design delay), a limit cycle's (above), and, in real
time with `SAC_K_DLY_EN` on, the one the loop's measured delay allows. A host that holds the autopilot up
makes it answer only the newest of the samples waiting, and the simulator flies each answer until the next:
a command held for h samples acts with a delay of up to 1 + h samples. The worst hold of the last 5 s of
sensor time, rounded up to a delay of 2, 3, 4, 6, 8, 12, 16, 24, 32, 48 or 64 samples, gives the stability
limit there, times `SAC_KMAX_MRG` (160 at 2 samples, 15 at 24, 3.6 at 64 with the defaults); K above it is
clipped, and the bound comes back a window after the host stops. The first lowering to each new low is said
in the log ("the host holds the loop up"), and `autopilot.json` keeps `gain_bound` (the bound at the end, the
worst hold, how often the delay lowered the bound). On a machine whose hypervisor took 40 % of the CPU away,
the hover climbed to K = 160 and rolled over with the bound fixed; with it following the delay, it stayed
within 0.003 rad of level.

A landing a failsafe started goes on after the monitor recovers (the operator takes over with
`vtav gcs takeoff` once landed, or `vtav gcs setpoint --height-m` in the air); on the ground the vehicle
disarms after `COM_DISARM_LAND` as after any landing. The other actions are for experiments: 0 zero thrust
(the vehicle falls), 1 the trim speeds, 2 the last command held. The GPS is not a failsafe: without it the
estimator carries on (docs/estimator.md, "Without GPS").

## Saved parameters

Only what an operator changed is saved, not the whole table:
`{"format": "vtav-param-changes/1", "changes": {"NAME": value}}`, written atomically by a thread of its own
(the control loop never waits for the disk). A change back to the scenario's value removes the entry. A
file of the earlier whole-table form is read once as the changes of every value that differs from the
declared default, and rewritten in this form.

A saved entry that is unknown (a parameter since retired, such as `CTL_RATE_HZ`), out of range, or that
does not bind with the rest (below) is set aside with a warning and never silently dropped: it is kept
with its reason in `params.json.rejected` beside the file (a JSON list of records), and the autopilot
starts on the rest. A file that cannot be read as a whole is set aside the same way, with its text. The
warning is in the autopilot's log, in its zenoh status (`param_notices`) and sent as a MAVLink STATUSTEXT.
A scenario or session whose values do not bind refuses the start (exit code 2) with the reason.

## What a change must pass

A parameter set (over zenoh, the MAVLink link, or the controller switch, which sets `CTL_TYPE`) is checked
twice: its value against the declared range, then, at the step boundary where it would apply, the whole
set of values with it is *bound*: the mixer and its decoupling inverse, the trim, the loop gain, the bound
of the adaptive gain K (with `SAC_K_MAX = 0`, `SAC_KMAX_MRG` times the discrete stability limit at the
rate and delay in use; a limit that cannot be computed refuses the change, the bound never becomes
"unbounded"), the gains of both laws and the estimator's noise figures. Only a set that binds is stored
and acknowledged; one that does not is refused with the parameter, the derived quantity and what would
be accepted, and the previous values stay in force. With the PID flying, SAC values that do not bind are
accepted, and a switch to the SAC is then refused with the reason. The `EST_*` parameters change only
while disarmed (the estimator restarts with them).

## Arming, disarming, takeoff and landing

**Before arming** these checks must pass, in this order (the first that fails is the refusal's reason,
also in the status as `prearm_failure`): sensor samples have arrived and have not timed out
(`FS_SENS_TO`); with the real estimator (`EST_MODE = 0`) a GPS fix has come and the estimator is
aligned; with the truth estimator the simulator sends ground truth; no failsafe monitor is tripped (an
estimator that disagrees with itself after a hard touchdown, say: `failsafe: estimator active`, until it
clears, as PX4's commander refuses); the battery is not at its critical level (`BAT_CRIT_THR`) nor
empty. The scenario's `arm` says when arming is tried: at release (`"release"`), as soon as the checks
pass (`"auto"`, `COM_AUTO_ARM = 1`, tried every 100 samples), or only on an operator's arm (`"manual"`).
An operator's disarm, and an automatic one after landing, hold until the next arm command.

**Where the vehicle is.** Heights are above home, the origin of the autopilot's local frame: the ground
under the simulator's start point, which the runners give the autopilot (`--home`, from the scenario),
or else the first position fix. The land detector (`LND_*`, after PX4's) reports on the ground, in the
air, or touching down / taking off, from the vertical speed, the collective thrust against hover, the
roll and pitch rates and the height; a scenario without ground is in the air throughout.

**A plain disarm is refused unless the land detector says landed**: `vtav gcs disarm` exits 1 with
"refused: in flight; land first (vtav gcs land) or --force", and
MAV_CMD_COMPONENT_ARM_DISARM gets MAV_RESULT_DENIED and a STATUSTEXT with the reason. A forced disarm
(`vtav gcs disarm --force`, or param2 = 21196 on MAVLink, as PX4 and ArduPilot) stops the rotors at once,
in the air too, and the log says so.

**Landing** (`vtav gcs land`, MAV_CMD_NAV_LAND) needs the height hold (`HGT_HOLD_EN = 1`): the height
reference descends at `NAV_LAND_SPEED` with the attitude level; when the detector sees ground contact
(low and still while descending) the rotors are cut over `NAV_CUT_TIME`; once landed the rotors idle and,
`COM_DISARM_LAND` seconds later, the vehicle disarms by itself. **Takeoff** (`vtav gcs takeoff
--height-m H`, MAV_CMD_NAV_TAKEOFF with the altitude above mean sea level in param7, NaN for
`NAV_TKO_HGT`) needs an armed vehicle on the ground: arming on the ground idles the rotors until the
takeoff, which climbs at `NAV_TKO_SPEED` to H and then holds; with no takeoff `COM_DISARM_PRFLT`
seconds after arming (10 s; PX4's pre-flight disarm), the vehicle disarms by itself. A height setpoint
during a takeoff or a landing ends it and holds that height; on the ground a height setpoint is refused
(take off first).

## The battery

The simulator's pack reports itself in BATTERY_STATUS (10 Hz; `docs/simulator.md`); the autopilot takes
the remaining charge as the pack gives it (a whole percent) and judges it (`autopilot/commander/battery.py`):
**low** at or below `BAT_LOW_THR` (a warning: the console, and a STATUSTEXT of severity warning on the
MAVLink link), **critical** at or below `BAT_CRIT_THR` (severity critical), **empty** when the pack says it
has cut off (severity emergency; its rotors have stopped). With `BAT_CRIT_ACT = 1` the critical level
lands the vehicle where it is: the land command above, with source `battery` in the command log, on the
first report at the critical level that finds the vehicle armed and holding or taking off. Like any
landing it needs the height hold; without it the landing is refused, with the reason in the command log,
and the vehicle only warns (as with `BAT_CRIT_ACT = 0`). It is asked for once: an operator may fly on (a
height setpoint ends the landing), and the vehicle does not land by itself again until the level has been
left and entered again. Arming is refused at the critical level and empty. `BAT_CRIT_THR` may not be above
`BAT_LOW_THR` (a set that would make it so is refused); 0 turns a level off.
"""


def _scenario_keys() -> str:
    """The table of the scenario keys that are parameters (autopilot.config.SCENARIO_PARAMS)."""
    rows = ["| scenario key (`[autopilot]`) | parameter | values |", "|---|---|---|"]
    for sp in SCENARIO_PARAMS:
        values = ", ".join(f"`{toml_text(k)}` = {v}" for k, v in sp.values.items())
        rows.append(f"| {sp.key} | `{sp.param}` | {_cell(values)} |")  # plain: "| `" starts a parameter row
    return "\n".join(rows)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _row(p: ParamDef) -> str:
    cells = [
        f"`{p.name}`",
        p.symbol or "",
        p.type,
        format_number(p.default, _DIGITS),
        format_number(p.min, _DIGITS),
        format_number(p.max, _DIGITS),
        p.unit,
        p.description,
    ]
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def render_markdown(table: tuple[ParamDef, ...] = PARAMS) -> str:
    """The parameter reference page, as Markdown.

    Parameters
    ----------
    table : tuple of ParamDef
        The declared parameters (default: the autopilot's table).

    Returns
    -------
    str
        A header saying the page is generated, the groups, and one table row per parameter in table
        order (which is also the MAVLink parameter index order).
    """
    lines = [
        "# Parameters",
        "",
        "<!-- Generated by `python -m autopilot.params.docs` from the parameter table: do not edit -->",
        "",
        "Generated from `autopilot/params/table.py`: edit the table, then run"
        " `python -m autopilot.params.docs`.",
        "Rows are in table order, which is also the index order of the MAVLink parameter protocol.",
        "Ranges are inclusive; `int` parameters take whole numbers only.",
        "",
        "| group | what |",
        "|---|---|",
    ]
    lines += [f"| `{g}` | {_cell(what)} |" for g, what in GROUPS.items()]
    lines += [
        "",
        "| name | symbol | type | default | min | max | unit | description |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [_row(p) for p in table]
    return "\n".join(lines) + "\n" + RULES.replace("{scenario_keys}", _scenario_keys())


def main(argv: list[str] | None = None) -> int:
    """Write docs/parameters.md (or with ``--check``, exit 1 if it is stale)."""
    parser = argparse.ArgumentParser(prog="python -m autopilot.params.docs", description=__doc__)
    parser.add_argument("--check", action="store_true", help="do not write; exit 1 if the page is stale")
    parser.add_argument("--output", type=Path, default=DOCS_PATH, help=f"default: {DOCS_PATH}")
    args = parser.parse_args(argv)
    text = render_markdown()
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is stale; run `python -m autopilot.params.docs`", file=sys.stderr)
            return 1
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text, encoding="utf-8")
    print(f"wrote {args.output} ({len(PARAMS)} parameters)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

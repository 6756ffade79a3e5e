"""Roll and pitch attitude controller: two axes of one law (SAC or PID) behind one interface; its factory."""

from __future__ import annotations

from typing import Any, Protocol

from autopilot.control.pid import PidAxis
from autopilot.control.sac import SacAxis
from protocols.kinds import CONTROLLER_KINDS, ControllerKind

KINDS: tuple[ControllerKind, ...] = CONTROLLER_KINDS  # in the order of CTL_TYPE


class AxisController(Protocol):
    """What every one-axis law provides (:class:`SacAxis`, :class:`PidAxis`)."""

    kind: ControllerKind

    def update(
        self,
        dt: float,
        angle_rad: float,
        rate_rad_s: float,
        ref_rad: float = 0.0,
        ref_rate_rad_s: float = 0.0,
    ) -> float: ...

    def reset(self) -> None: ...

    def start_from(
        self,
        v_prev: float,
        angle_rad: float,
        rate_rad_s: float,
        ref_rad: float = 0.0,
        ref_rate_rad_s: float = 0.0,
        dt: float | None = None,
    ) -> bool: ...

    def status(self) -> dict[str, Any]: ...

    def record_fields(self) -> tuple: ...

    def set_gains(self, **kw: float) -> None: ...

    def gains(self) -> dict[str, float]: ...


_AXIS_CLASSES: dict[str, type] = {ControllerKind.SAC: SacAxis, ControllerKind.PID: PidAxis}


class AttitudeController:
    """Roll and pitch axes of the same kind; the per-step path is plain floats.

    Parameters
    ----------
    kind : {'sac', 'pid'}
        The law of both axes.
    axes : tuple of (roll axis, pitch axis)
        Two :class:`SacAxis` or two :class:`PidAxis` (distinct objects).
    """

    __slots__ = ("kind", "_roll", "_pitch", "_roll_update", "_pitch_update")

    def __init__(self, kind: ControllerKind | str, axes: tuple[AxisController, AxisController]) -> None:
        if kind not in _AXIS_CLASSES:
            accepted = ", ".join(map(repr, ControllerKind.names()))
            raise ValueError(f"kind: {kind!r} is not accepted; accepted: {accepted}")
        kind = ControllerKind(kind)
        if len(axes) != 2:
            raise ValueError(f"axes: {len(axes)} axes given; accepted: (roll, pitch)")
        roll, pitch = axes
        cls = _AXIS_CLASSES[kind]
        for name, axis in (("roll", roll), ("pitch", pitch)):
            if not isinstance(axis, cls):
                raise ValueError(
                    f"axes: the {name} axis is a {type(axis).__name__}; "
                    f"accepted for kind {kind.value!r}: {cls.__name__}"
                )
        if roll is pitch:
            raise ValueError("axes: roll and pitch are the same object; accepted: two distinct axes")
        self.kind = kind
        self._roll = roll
        self._pitch = pitch
        self._roll_update = roll.update
        self._pitch_update = pitch.update

    @property
    def roll(self) -> AxisController:
        """The roll axis."""
        return self._roll

    @property
    def pitch(self) -> AxisController:
        """The pitch axis."""
        return self._pitch

    def update(
        self,
        dt: float,
        roll_rad: float,
        pitch_rad: float,
        roll_rate_rad_s: float,
        pitch_rate_rad_s: float,
        ref_roll_rad: float = 0.0,
        ref_pitch_rad: float = 0.0,
        ref_roll_rate_rad_s: float = 0.0,
        ref_pitch_rate_rad_s: float = 0.0,
    ) -> tuple[float, float]:
        """Advance both axes one control period ``dt`` (s); return ``(v_roll, v_pitch)`` (rad/s^2).

        Angles and rates in the paper's frame (roll ``phi``, pitch ``theta``, z up). If the pitch axis
        raises (non-finite input), the roll axis has already stepped.
        """
        return (
            self._roll_update(dt, roll_rad, roll_rate_rad_s, ref_roll_rad, ref_roll_rate_rad_s),
            self._pitch_update(dt, pitch_rad, pitch_rate_rad_s, ref_pitch_rad, ref_pitch_rate_rad_s),
        )

    def reset(self) -> None:
        """Reset both axes to their initial state."""
        self._roll.reset()
        self._pitch.reset()

    def set_k_bound(self, k_max: float) -> None:
        """Both SAC axes bounded at ``k_max`` (``autopilot/control/gain_bound.py``: the binding's, a limit cycle's or
        the loop's measured delay's): a ``K`` above it is clipped and kept aside for when the bound rises again
        (``control/sac.py``), nothing else of the state changes. Nothing for the PID, which has no adaptive
        gain."""
        if self.kind == ControllerKind.SAC:
            for axis in (self._roll, self._pitch):
                axis.set_k_bound(k_max)

    def start_from(
        self,
        v_roll: float,
        v_pitch: float,
        roll_rad: float,
        pitch_rad: float,
        roll_rate_rad_s: float,
        pitch_rate_rad_s: float,
        ref_roll_rad: float = 0.0,
        ref_pitch_rad: float = 0.0,
        ref_roll_rate_rad_s: float = 0.0,
        ref_pitch_rate_rad_s: float = 0.0,
        *,
        dt: float | None = None,
    ) -> bool:
        """Take over from the previous law bumplessly: reset both axes, then back-calculate their integrals.

        ``v_roll, v_pitch`` (rad/s^2) are the previous law's last outputs; the other arguments are the inputs
        of the next :meth:`update`, in its order (paper frame), which will then return ``(v_roll, v_pitch)``.
        Called with the previous law's last inputs instead, the first output differs from the last by this
        law's response to one step's change of the inputs. ``dt`` (s), if given, is only checked.

        Returns
        -------
        bool
            True if both axes start bumpless; False if either cannot (zero integral gain, ``K(0) = 0``,
            non-finite values), that axis being left as reset (see ``SacAxis.start_from``).
        """
        roll_ok = self._roll.start_from(v_roll, roll_rad, roll_rate_rad_s, ref_roll_rad, ref_roll_rate_rad_s, dt)
        pitch_ok = self._pitch.start_from(
            v_pitch, pitch_rad, pitch_rate_rad_s, ref_pitch_rad, ref_pitch_rate_rad_s, dt
        )
        return roll_ok and pitch_ok

    def record_fields(self) -> tuple:
        """``(y_a_roll, y_a_pitch, k_roll, k_pitch, bound_active, k_max)`` of the last step, for its record:
        ``bound_active`` of either axis, the bound of roll's (both axes are bounded alike). None where the law
        has no such value (the PID)."""
        ya_r, k_r, active_r, k_max = self._roll.record_fields()
        ya_p, k_p, active_p, _ = self._pitch.record_fields()
        return ya_r, ya_p, k_r, k_p, bool(active_r or active_p), k_max

    def status(self) -> dict[str, Any]:
        """``{'roll': axis status, 'pitch': axis status, 'kind': kind}``."""
        return {"roll": self._roll.status(), "pitch": self._pitch.status(), "kind": self.kind}

    def set_gains(self, **kw: float) -> None:
        """Apply the same gain change to both axes (bumpless; checked on both before either changes)."""
        probe = type(self._roll)(**self._roll.gains())
        probe.set_gains(**kw)  # raises ValueError before anything real changes
        self._roll.set_gains(**kw)
        self._pitch.set_gains(**kw)

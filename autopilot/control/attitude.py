"""Roll and pitch attitude controller: two axes of one law (SAC or PID) behind one interface; its factory."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from autopilot.control.decoupling import Mixer
from autopilot.control.pid import PidAxis
from autopilot.control.sac import SacAxis
from autopilot.control.stability import sac_gain_limit

KINDS: tuple[str, ...] = ("sac", "pid")


class AxisController(Protocol):
    """What every one-axis law provides (:class:`SacAxis`, :class:`PidAxis`)."""

    kind: str

    def update(
        self,
        dt: float,
        angle_rad: float,
        rate_rad_s: float,
        ref_rad: float = 0.0,
        ref_rate_rad_s: float = 0.0,
    ) -> float: ...

    def reset(self) -> None: ...

    def status(self) -> dict[str, Any]: ...

    def set_gains(self, **kw: float) -> None: ...

    def gains(self) -> dict[str, float]: ...


_AXIS_CLASSES: dict[str, type] = {"sac": SacAxis, "pid": PidAxis}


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

    def __init__(self, kind: str, axes: tuple[AxisController, AxisController]) -> None:
        if kind not in _AXIS_CLASSES:
            raise ValueError(f"kind: {kind!r} is not accepted; accepted: {', '.join(map(repr, KINDS))}")
        if len(axes) != 2:
            raise ValueError(f"axes: {len(axes)} axes given; accepted: (roll, pitch)")
        roll, pitch = axes
        cls = _AXIS_CLASSES[kind]
        for name, axis in (("roll", roll), ("pitch", pitch)):
            if not isinstance(axis, cls):
                raise ValueError(
                    f"axes: the {name} axis is a {type(axis).__name__}; "
                    f"accepted for kind {kind!r}: {cls.__name__}"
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

    def status(self) -> dict[str, Any]:
        """``{'roll': axis status, 'pitch': axis status, 'kind': kind}``."""
        return {"roll": self._roll.status(), "pitch": self._pitch.status(), "kind": self.kind}

    def set_gains(self, **kw: float) -> None:
        """Apply the same gain change to both axes (bumpless; checked on both before either changes)."""
        probe = type(self._roll)(**self._roll.gains())
        probe.set_gains(**kw)  # raises ValueError before anything real changes
        self._roll.set_gains(**kw)
        self._pitch.set_gains(**kw)


def sac_k_max(params: Mapping[str, float], rate_hz: float, delay_samples: int, loop_gain: float) -> float:
    """The bound of the adaptive gain: ``SAC_K_MAX``, or when it is 0, ``SAC_KMAX_MRG`` times the
    discrete stability limit (:func:`~autopilot.control.stability.sac_gain_limit`) at the given rate,
    delay and loop gain.

    Raises
    ------
    ValueError
        If the automatic bound is requested and no frozen ``K`` stabilises the sampled loop.
    """
    k_max = float(params["SAC_K_MAX"])
    if k_max > 0.0:
        return k_max
    limit = sac_gain_limit(
        float(rate_hz),
        int(delay_samples),
        float(loop_gain),
        float(params["SAC_KP"]),
        float(params["SAC_KI"]),
        float(params["SAC_KD"]),
        float(params["SAC_PFC_Q"]),
        float(params["SAC_PFC_P"]),
    )
    if limit <= 0.0:
        raise ValueError(
            f"SAC_K_MAX: automatic bound impossible, no frozen K stabilises the loop at {rate_hz} Hz with "
            f"{delay_samples} sample(s) of delay and loop gain {loop_gain}; "
            "accepted: raise the control rate, or set SAC_K_MAX explicitly"
        )
    return float(params["SAC_KMAX_MRG"]) * limit


def kind_from_param(value: int | str) -> str:
    """Map ``CTL_TYPE`` (0 sac, 1 pid) or a kind name to ``'sac'`` / ``'pid'``."""
    if isinstance(value, str):
        if value in KINDS:
            return value
    elif not isinstance(value, bool) and value in (0, 1):
        return KINDS[int(value)]
    raise ValueError(f"kind: {value!r} is not accepted; accepted: 'sac', 'pid', 0 (sac) or 1 (pid)")


def make_controller(
    kind: str | int | None,
    params: Mapping[str, float],
    *,
    rate_hz: float = 1000.0,
    delay_samples: int = 0,
    loop_gain: float | None = None,
) -> AttitudeController:
    """Build the attitude controller from the parameters.

    Parameters
    ----------
    kind : {'sac', 'pid'}, 0, 1 or None
        The law; ``None`` takes ``CTL_TYPE`` from ``params``.
    params : mapping
        Parameter name -> value (``ParamStore`` or ``ParamStore.as_dict()``): ``SAC_*`` or ``PID_*``, and for
        the automatic SAC bound ``VEH_*``, ``CTL_TRIM*``, ``CTL_DECOUPLE``.
    rate_hz : float
        Control rate used by the automatic bound of ``K`` (Hz).
    delay_samples : int
        Whole samples of input delay used by the automatic bound.
    loop_gain : float, optional
        Loop gain used by the automatic bound; by default that of :meth:`Mixer.from_params`.
    """
    kind = kind_from_param(params["CTL_TYPE"] if kind is None else kind)
    if kind == "pid":
        gains = {"kp": params["PID_KP"], "ki": params["PID_KI"], "kd": params["PID_KD"]}
        return AttitudeController("pid", (PidAxis(**gains), PidAxis(**gains)))
    k_max = float(params["SAC_K_MAX"])
    if k_max <= 0.0:
        if loop_gain is None:
            loop_gain = Mixer.from_params(params).loop_gain()
        k_max = sac_k_max(params, rate_hz, delay_samples, loop_gain)
    sac = {
        "kp": params["SAC_KP"],
        "ki": params["SAC_KI"],
        "kd": params["SAC_KD"],
        "gamma": params["SAC_GAMMA"],
        "sigma": params["SAC_SIGMA"],
        "k0": params["SAC_K0"],
        "pfc_q": params["SAC_PFC_Q"],
        "pfc_p": params["SAC_PFC_P"],
        "k_max": k_max,
        "dead_zone": params["SAC_DEADZONE"],
    }
    return AttitudeController("sac", (SacAxis(**sac), SacAxis(**sac)))

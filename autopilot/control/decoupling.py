"""Decoupling matrix and mixer: axis commands ``v`` to fan speed commands, from the controller's belief.

Paper frame (Section 2.2 and Appendix A): body x forward, y left, z up; fan 0 at ``(+l0, 0)``, fan 1 at
``(-a, -b)``, fan 2 at ``(-a, +b)``; ``f_i = alpha_i omega_i^2`` and

    tau_x = -b (f1 - f2),   tau_y = -l0 f0 + a (f1 + f2),   F_z = f0 + f1 + f2.

With ``M = [[0, -b/Ix, b/Ix], [-l0/Iy, a/Iy, a/Iy], [1/m, 1/m, 1/m]]`` (rows roll, pitch, z; columns fans
0, 1, 2) the linearisation about the trim speeds ``omega_it`` (``omega_i = omega_it + delta_omega_i``) is
``(phi'', theta'', z'') = B delta_omega`` with ``B = M diag(2 alpha_i omega_it)``. Two readings of ``D``
(``delta_omega = D v``) are offered:

- ``'printed'``: ``D = inv(M diag(2 alpha_i))``, the Appendix's ``inv(2 alpha M)``; then ``B D = omega_t I``
  at the nominal trim (about 5.42), which is what reproduces the paper's gain plots (the default);
- ``'inverse_b'``: ``D = inv(B)``, so ``B D = I`` as Section 2.2 intends.

The model is always the controller's own belief (its parameters), never the simulator's truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

READINGS: tuple[str, ...] = ("printed", "inverse_b")

G_M_S2 = 9.81


@dataclass(frozen=True)
class VehicleModel:
    """The controller's belief about the vehicle (Table 1 of the paper by default).

    Attributes
    ----------
    mass_kg : float
        Mass ``m``.
    ixx_kg_m2, iyy_kg_m2, izz_kg_m2 : float
        Principal inertias ``Ix, Iy, Iz``.
    arm_a_m, arm_b_m, arm_l0_m : float
        Fan geometry ``a, b, l0`` (paper frame, see the module docstring).
    alpha : tuple of float
        Thrust coefficients ``alpha_i`` (N per (rad/s)^2), ``f_i = alpha_i omega_i^2``.
    omega_max_rad_s : float
        Rotor speed upper bound ``Omega``.
    """

    mass_kg: float = 4.5
    ixx_kg_m2: float = 1.0 / 25.0
    iyy_kg_m2: float = 1.0 / 25.0
    izz_kg_m2: float = 3.0 / 25.0
    arm_a_m: float = 0.2 / math.sqrt(3.0)
    arm_b_m: float = 0.2
    arm_l0_m: float = 2.0 * 0.2 / math.sqrt(3.0)
    alpha: tuple[float, float, float] = (0.5, 0.5, 0.5)
    omega_max_rad_s: float = 10.0

    def __post_init__(self) -> None:
        for name in (
            "mass_kg",
            "ixx_kg_m2",
            "iyy_kg_m2",
            "izz_kg_m2",
            "arm_a_m",
            "arm_b_m",
            "arm_l0_m",
            "omega_max_rad_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(
                    f"VehicleModel.{name}: {value!r} is not accepted; accepted: a finite number > 0"
                )
        if len(self.alpha) != 3 or not all(math.isfinite(x) and x > 0 for x in self.alpha):
            raise ValueError(
                f"VehicleModel.alpha: {self.alpha!r} is not accepted; accepted: three finite numbers > 0"
            )

    def hover_trim_rad_s(self, g_m_s2: float = G_M_S2) -> tuple[float, float, float]:
        """Equal-speed hover trim ``omega_t = sqrt(m g / sum(alpha_i))`` (5.4249 rad/s nominal)."""
        w = math.sqrt(self.mass_kg * g_m_s2 / sum(self.alpha))
        return (w, w, w)


def m_matrix(model: VehicleModel) -> np.ndarray:
    """The paper's ``M`` (rows roll, pitch, z; columns fans 0, 1, 2)."""
    a, b, l0 = model.arm_a_m, model.arm_b_m, model.arm_l0_m
    ix, iy, m = model.ixx_kg_m2, model.iyy_kg_m2, model.mass_kg
    return np.array(
        [
            [0.0, -b / ix, b / ix],
            [-l0 / iy, a / iy, a / iy],
            [1.0 / m, 1.0 / m, 1.0 / m],
        ]
    )


def input_matrix(model: VehicleModel, trim_rad_s: Sequence[float]) -> np.ndarray:
    """Linearised input matrix ``B = M diag(2 alpha_i omega_it)``.

    ``(phi'', theta'', z'') = B delta_omega`` about the trim speeds ``omega_it`` (rad/s).
    """
    trim = _check_trim(trim_rad_s)
    return m_matrix(model) @ np.diag([2.0 * al * w for al, w in zip(model.alpha, trim, strict=True)])


def decoupling_matrix(
    model: VehicleModel, trim_rad_s: Sequence[float], reading: str = "printed"
) -> np.ndarray:
    """The decoupling matrix ``D`` (``delta_omega = D v``).

    Parameters
    ----------
    model : VehicleModel
        The controller's belief.
    trim_rad_s : sequence of 3 float
        Trim speeds ``omega_it`` (rad/s); used by ``'inverse_b'`` (and checked for both readings).
    reading : {'printed', 'inverse_b'}
        ``'printed'``: ``inv(M diag(2 alpha_i))``; ``'inverse_b'``: ``inv(B)``.

    Returns
    -------
    numpy.ndarray
        3x3, columns ``v_roll, v_pitch, v_z``, rows fans 0, 1, 2.
    """
    trim = _check_trim(trim_rad_s)
    if reading == "printed":
        return np.linalg.inv(m_matrix(model) @ np.diag([2.0 * al for al in model.alpha]))
    if reading == "inverse_b":
        if min(trim) <= 0.0:
            raise ValueError(f"trim_rad_s: {trim!r} is not accepted for 'inverse_b'; accepted: all > 0")
        return np.linalg.inv(input_matrix(model, trim))
    raise ValueError(f"reading: {reading!r} is not accepted; accepted: {', '.join(map(repr, READINGS))}")


def reading_from_index(index: int) -> str:
    """Map the ``CTL_DECOUPLE`` parameter (0 printed, 1 inverse_b) to a reading name."""
    if index not in (0, 1):
        raise ValueError(f"CTL_DECOUPLE: {index!r} is not accepted; accepted: 0 (printed), 1 (inverse_b)")
    return READINGS[int(index)]


class Mixer:
    """Commanded rotor speeds ``omega = trim + D v`` (rad/s), in plain floats.

    Parameters
    ----------
    d_matrix : array_like, 3x3
        Decoupling matrix (rows fans, columns ``v_roll, v_pitch, v_z``).
    trim_rad_s : sequence of 3 float
        Trim speeds (rad/s).
    b_matrix : array_like, 3x3, optional
        The believed input matrix ``B``; needed by :meth:`loop_gain`.
    omega_max_rad_s : float, optional
        When given, clamp each command to ``[0, omega_max_rad_s]`` (``CTL_CLAMP``). By default the
        commands are not clamped: the paper's unmodeled case needs them to pass the rotor lag unclipped.
    """

    __slots__ = (
        "_d",
        "_trim",
        "_b",
        "_omega_max",
        "_d00",
        "_d01",
        "_d02",
        "_d10",
        "_d11",
        "_d12",
        "_d20",
        "_d21",
        "_d22",
        "_t0",
        "_t1",
        "_t2",
    )

    def __init__(
        self,
        d_matrix: np.ndarray | Sequence[Sequence[float]],
        trim_rad_s: Sequence[float],
        b_matrix: np.ndarray | Sequence[Sequence[float]] | None = None,
        omega_max_rad_s: float | None = None,
    ) -> None:
        d = np.asarray(d_matrix, dtype=float)
        if d.shape != (3, 3) or not np.all(np.isfinite(d)):
            raise ValueError(f"d_matrix: shape {d.shape} is not accepted; accepted: a finite 3x3 matrix")
        self._d = d.copy()
        self._trim = _check_trim(trim_rad_s)
        if b_matrix is not None:
            b = np.asarray(b_matrix, dtype=float)
            if b.shape != (3, 3) or not np.all(np.isfinite(b)):
                raise ValueError(f"b_matrix: shape {b.shape} is not accepted; accepted: a finite 3x3 matrix")
            self._b: np.ndarray | None = b.copy()
        else:
            self._b = None
        if omega_max_rad_s is not None and not (math.isfinite(omega_max_rad_s) and omega_max_rad_s > 0):
            raise ValueError(
                f"omega_max_rad_s: {omega_max_rad_s!r} is not accepted; accepted: None or a finite number > 0"
            )
        self._omega_max = omega_max_rad_s
        (
            (self._d00, self._d01, self._d02),
            (self._d10, self._d11, self._d12),
            (self._d20, self._d21, self._d22),
        ) = (tuple(float(x) for x in row) for row in d)
        self._t0, self._t1, self._t2 = self._trim

    @classmethod
    def from_model(
        cls,
        model: VehicleModel,
        trim_rad_s: Sequence[float],
        reading: str = "printed",
        clamp: bool = False,
    ) -> Mixer:
        """Build ``D`` and ``B`` from the belief; ``clamp`` clamps to ``[0, model.omega_max_rad_s]``."""
        return cls(
            decoupling_matrix(model, trim_rad_s, reading),
            trim_rad_s,
            b_matrix=input_matrix(model, trim_rad_s),
            omega_max_rad_s=model.omega_max_rad_s if clamp else None,
        )

    @property
    def d_matrix(self) -> np.ndarray:
        """A copy of ``D``."""
        return self._d.copy()

    @property
    def trim_rad_s(self) -> tuple[float, float, float]:
        """The trim speeds (rad/s)."""
        return self._trim

    def mix(self, v_roll: float, v_pitch: float, v_z: float = 0.0) -> tuple[float, float, float]:
        """Return the commanded rotor speeds ``(w0, w1, w2)`` (rad/s) for the axis commands.

        ``v_roll``, ``v_pitch`` in rad/s^2 and ``v_z`` in m/s^2 (the decoupled double integrators).
        """
        w0 = self._t0 + self._d00 * v_roll + self._d01 * v_pitch + self._d02 * v_z
        w1 = self._t1 + self._d10 * v_roll + self._d11 * v_pitch + self._d12 * v_z
        w2 = self._t2 + self._d20 * v_roll + self._d21 * v_pitch + self._d22 * v_z
        top = self._omega_max
        if top is not None:
            w0 = min(max(w0, 0.0), top)
            w1 = min(max(w1, 0.0), top)
            w2 = min(max(w2, 0.0), top)
        return w0, w1, w2

    def loop_gain(self) -> float:
        """The gain the believed plant puts in each attitude loop: ``max |(B D)_jj|`` over roll and pitch.

        ``omega_t`` (about 5.42) for the printed reading at the nominal trim, 1 for ``inverse_b``. The larger
        of the two diagonal entries is used because it gives the smaller (safer) stability limit of ``K``.
        """
        if self._b is None:
            raise ValueError("Mixer.loop_gain: no b_matrix was given; build the mixer with Mixer.from_model")
        bd = self._b @ self._d
        return float(max(abs(bd[0, 0]), abs(bd[1, 1])))


def _check_trim(trim_rad_s: Sequence[float]) -> tuple[float, float, float]:
    trim = tuple(float(x) for x in trim_rad_s)
    if len(trim) != 3 or not all(math.isfinite(x) and x >= 0.0 for x in trim):
        raise ValueError(
            f"trim_rad_s: {tuple(trim_rad_s)!r} is not accepted; accepted: three finite speeds >= 0 rad/s"
        )
    return trim  # type: ignore[return-value]

"""Discrete-time stability limit of the frozen SAC gain K (the basis of the automatic adaptation bound).

The loop modelled, per axis, sampled at ``rate_hz`` (period ``T``):

- plant ``loop_gain / s^2`` (the believed ``B D`` diagonal times the double integrator), discretised with a
  zero-order hold: ``y+ = y + T ydot + g T^2/2 u``, ``ydot+ = ydot + g T u``;
- ``delay_samples`` whole samples of input delay: ``u[k] = v[k - delay_samples]``;
- the controller exactly as :class:`~autopilot.control.sac.SacAxis` runs it (forward-Euler integral, ZOH PFC,
  ``y_a[k] = KP y + KI I + KD ydot + y_pfc``, ``v = -K y_a``), with ``K`` frozen.

The closed-loop state matrix is ``A(K) = A0 + K A1``. Small ``K`` is unstable too (three poles at ``s = 0``
break away into the right half plane), so the stable set is an interval ``(k_lo, k_hi)``: it is bracketed
on a logarithmic grid of ``K`` and both ends are refined by bisection on the spectral radius.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from autopilot.control.sac import check_gain, pfc_coefficients

_K_GRID_MIN = 1e-6
_K_GRID_MAX = 1e9
_K_GRID_STEP = 1.15
_BISECT_REL_TOL = 1e-9
_DELAY_REL_TOL = 1e-2  # the limits at measured delays: the largest stable K found to 1 %, from below


def sac_loop_matrices(
    rate_hz: float,
    delay_samples: int,
    loop_gain: float,
    kp: float,
    ki: float,
    kd: float,
    pfc_q: float,
    pfc_p: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(A0, A1)`` with the discrete closed-loop matrix ``A(K) = A0 + K A1``.

    The state is ``[y, ydot, I, y_pfc, v[k-1], ..., v[k-delay_samples]]``.
    """
    t = 1.0 / rate_hz
    d = delay_samples
    n = 4 + d
    a_pfc, b_pfc = pfc_coefficients(t, pfc_q, pfc_p)
    a0 = np.zeros((n, n))
    a0[0, 0] = 1.0
    a0[0, 1] = t
    a0[1, 1] = 1.0
    a0[2, 0] = t
    a0[2, 2] = 1.0
    a0[3, 3] = a_pfc
    for j in range(1, d):  # the delay line shifts
        a0[4 + j, 4 + j - 1] = 1.0
    c = np.zeros(n)  # y_a = c x
    c[0], c[1], c[2], c[3] = kp, kd, ki, 1.0
    b_plant = np.zeros(n)
    b_plant[0] = loop_gain * t * t / 2.0
    b_plant[1] = loop_gain * t
    # v = -K c x: the columns driven by v this step
    b_v = np.zeros(n)
    b_v[3] = b_pfc
    if d == 0:
        b_v += b_plant
    else:
        b_v[4] = 1.0  # v[k] enters the delay line
        a0 += np.outer(b_plant, np.eye(n)[4 + d - 1])  # the oldest v drives the plant
    a1 = -np.outer(b_v, c)
    return a0, a1


def spectral_radius(a: np.ndarray) -> float:
    """Largest eigenvalue magnitude of a square matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(a))))


@functools.lru_cache(maxsize=256)
def sac_gain_range(
    rate_hz: float,
    delay_samples: int,
    loop_gain: float,
    kp: float,
    ki: float,
    kd: float,
    pfc_q: float,
    pfc_p: float,
) -> tuple[float, float]:
    """The interval ``(k_lo, k_hi)`` of frozen ``K`` for which the discrete loop is stable.

    Parameters as :func:`sac_gain_limit`. Returns ``(0.0, 0.0)`` when no ``K`` on the searched range
    (1e-6 .. 1e9) is stable. If the stable set is not one interval, ``k_lo`` is the start of the highest
    stable interval.
    """
    rate_hz = check_gain("rate_hz", rate_hz, positive=True)
    loop_gain = check_gain("loop_gain", loop_gain, positive=True)
    if isinstance(delay_samples, bool) or int(delay_samples) != delay_samples or delay_samples < 0:
        raise ValueError(f"delay_samples: {delay_samples!r} is not accepted; accepted: an integer >= 0")
    gains = [
        check_gain(n, v) for n, v in (("kp", kp), ("ki", ki), ("kd", kd), ("pfc_q", pfc_q), ("pfc_p", pfc_p))
    ]
    a0, a1 = sac_loop_matrices(rate_hz, int(delay_samples), loop_gain, *gains)

    def stable(k: float) -> bool:
        return spectral_radius(a0 + k * a1) < 1.0

    n_grid = int(math.log(_K_GRID_MAX / _K_GRID_MIN) / math.log(_K_GRID_STEP)) + 1
    grid = [_K_GRID_MIN * _K_GRID_STEP**i for i in range(n_grid)]
    flags = [stable(k) for k in grid]
    if not any(flags):
        return 0.0, 0.0
    top = max(i for i, f in enumerate(flags) if f)
    bottom = top
    while bottom > 0 and flags[bottom - 1]:
        bottom -= 1
    k_hi = grid[top] if top == len(grid) - 1 else _bisect(stable, grid[top], grid[top + 1])
    k_lo = 0.0 if bottom == 0 else _bisect(lambda k: not stable(k), grid[bottom - 1], grid[bottom])
    return k_lo, k_hi


def sac_gain_limit(
    rate_hz: float,
    delay_samples: int,
    loop_gain: float,
    kp: float,
    ki: float,
    kd: float,
    pfc_q: float,
    pfc_p: float,
) -> float:
    """The largest frozen ``K`` for which the sampled SAC loop has spectral radius < 1.

    Parameters
    ----------
    rate_hz : float
        Control rate ``f_s`` (Hz), > 0.
    delay_samples : int
        Whole samples of input delay between the command and the plant (0: acts in the same sample).
    loop_gain : float
        Diagonal of the believed ``B D`` (:meth:`~autopilot.control.decoupling.Mixer.loop_gain`), > 0.
    kp, ki, kd, pfc_q, pfc_p : float
        The SAC filter and PFC, as :class:`~autopilot.control.sac.SacAxis`.

    Returns
    -------
    float
        The limit (about ``0.7 f_s`` with the printed ``D``, about half that with one sample of delay);
        0.0 when no ``K`` stabilises the loop. Cached.
    """
    return sac_gain_range(rate_hz, delay_samples, loop_gain, kp, ki, kd, pfc_q, pfc_p)[1]


@functools.lru_cache(maxsize=64)
def sac_delay_limits(
    rate_hz: float,
    delays: tuple[int, ...],
    loop_gain: float,
    kp: float,
    ki: float,
    kd: float,
    pfc_q: float,
    pfc_p: float,
) -> tuple[float, ...]:
    """The stability limit of frozen ``K`` (:func:`sac_gain_limit`) at each of ``delays`` (increasing), for
    a loop whose delay is measured as it flies (``autopilot/control/gain_bound.py``).

    The first is :func:`sac_gain_limit`'s. Each next one is searched below the one before (a longer delay is
    given no larger ``K``, which is conservative where the true limit would be larger): a step down by the
    grid factor until stable, then bisection. That takes tens of eigenvalue problems per delay instead of
    the full grid's hundreds. 0.0 where no ``K`` below the previous limit is stable (and at every longer
    delay after it). Cached.
    """
    ds = [int(d) for d in delays]
    if not ds or any(b <= a for a, b in zip(ds, ds[1:], strict=False)):
        raise ValueError(f"delays: {delays!r} is not accepted; accepted: increasing whole sample counts >= 0")
    first = sac_gain_limit(rate_hz, ds[0], loop_gain, kp, ki, kd, pfc_q, pfc_p)
    out = [first]
    for d in ds[1:]:
        hi = out[-1]
        if hi <= 0.0:
            out.append(0.0)
            continue
        a0, a1 = sac_loop_matrices(float(rate_hz), d, float(loop_gain), kp, ki, kd, pfc_q, pfc_p)

        def stable(k: float, a0=a0, a1=a1) -> bool:
            return spectral_radius(a0 + k * a1) < 1.0

        if stable(hi):
            out.append(hi)
            continue
        lo = hi / _K_GRID_STEP
        while lo > _K_GRID_MIN and not stable(lo):
            hi, lo = lo, lo / _K_GRID_STEP
        out.append(_bisect(stable, lo, hi, _DELAY_REL_TOL) if lo > _K_GRID_MIN else 0.0)
    return tuple(out)


def _bisect(pred, lo: float, hi: float, tol: float = _BISECT_REL_TOL) -> float:  # type: ignore[no-untyped-def]
    """Largest x in [lo, hi] with pred(x) true, given pred(lo) true and pred(hi) false (to ``tol`` of hi)."""
    while hi - lo > tol * hi:
        mid = 0.5 * (lo + hi)
        if pred(mid):
            lo = mid
        else:
            hi = mid
    return lo

"""``vtav sweep plot``: the results over one or two axes, one panel per controller. Over two axes a heat map:
the metric as colour where the run stayed bounded (settled, or not settled by the end: then marked ``n``), a
letter on a blank cell where it did not (``D`` diverged, ``E`` error). Over one axis: the metric against the
axis, the outcome as the marker; a point with no value of the metric (a run that did not settle has no settling
time, a diverged one no metric of the bounded runs) is drawn in a band of its own at the top of the panel, above a
dashed line and the axis' ticks, marked by its outcome, never at a value (0 s would read as settling at once).
Several rows in one cell (seeds, other axes) show the worst outcome and the median of the metric over the bounded
ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np

BOUNDED = ("settled", "not_settled")  # the runs whose metric is drawn as colour
RANK = {"settled": 0, "not_settled": 1, "diverged": 2, "error": 3}
LETTER = {"not_settled": "n", "diverged": "D", "error": "E"}
MARKER = {"settled": "o", "not_settled": "s", "diverged": "x", "error": "X"}
NO_VALUE_BAND = 0.85  # 1-D plots: the values are drawn below this share of the panel's height ...
NO_VALUE_Y = 0.925  # ... and a point without a value in the band above it, at this height


class PlotError(ValueError):
    """What to plot is not in the results; the message says what is."""


def outcomes(df):
    """Each row's outcome, ``error`` where the run produced no metrics."""
    return df["outcome"].where(df["error"].isna() & df["outcome"].notna(), "error")


def levels(col) -> list:
    """The distinct values of an axis column, sorted when they are numbers."""
    vals = list(dict.fromkeys(col.dropna().tolist()))
    try:
        return sorted(vals, key=float)
    except (TypeError, ValueError):
        return vals


def select(df, x: str, y: str | None, map_name: str | None):
    for k in (x, y):
        if k is not None and k not in df.columns:
            axes = [c for c in df.columns if c.split(".")[0] in ("simulator", "autopilot", "run")]
            raise PlotError(f"no column {k!r} in the results; the axes are: {', '.join(axes) or '(none)'}")
    if map_name is not None:
        if map_name not in set(df["map"]):
            raise PlotError(f"no map {map_name!r} in the results; maps: {', '.join(sorted(set(df['map'])))}")
        df = df[df["map"] == map_name]
    df = df[df[x].notna() & (df[y].notna() if y else True)]
    if df.empty:
        raise PlotError("no rows have values on " + (f"{x} and {y}" if y else x))
    return df


def plot(df, x: str, y: str | None, metric: str, out: Path, map_name: str | None = None, title: str = "") -> Path:
    """Draw the figure (:func:`figure`) to the PNG ``out`` (its folder made where it is not there)."""
    import matplotlib.pyplot as plt

    fig = figure(df, x, y, metric, map_name, title)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def figure(df, x: str, y: str | None, metric: str, map_name: str | None = None, title: str = ""):
    """The matplotlib figure of the results: a panel per controller; PlotError when what to plot is not there."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if metric not in df.columns:
        raise PlotError(f"no metric {metric!r} in the results")
    df = select(df, x, y, map_name).assign(_outcome=lambda d: outcomes(d))
    controllers = sorted(set(df["controller"]))
    fig, axs = plt.subplots(1, len(controllers), figsize=(5.2 * len(controllers), 4.4), squeeze=False)
    for ax, c in zip(axs[0], controllers, strict=True):
        part = df[df["controller"] == c]
        if y is None:
            _lines(ax, part, x, metric)
        else:
            _heat(fig, ax, part, x, y, metric, levels(df[x]), levels(df[y]))
        ax.set_title(f"{c.upper()}")
    fig.suptitle(title or f"{metric} over {x}" + (f" x {y}" if y else ""))
    if y is not None:  # what the letters mean, under the panels
        fig.text(0.5, 0.01, "colour: " + metric + " (blank: none)   " + "   ".join(
            f"{v}: {k.replace('_', ' ')}" for k, v in LETTER.items()), ha="center", fontsize=8)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
    else:
        fig.tight_layout()
    return fig


def _cell(rows, metric: str):
    """(worst outcome, median metric over the bounded rows) of the rows of one cell."""
    worst = max(rows["_outcome"], key=RANK.__getitem__)
    ok = rows[rows["_outcome"].isin(BOUNDED)][metric].dropna()
    return worst, (float(ok.median()) if len(ok) else np.nan)


def _heat(fig, ax, part, x, y, metric, xs, ys) -> None:
    from matplotlib import patheffects

    grid = np.full((len(ys), len(xs)), np.nan)
    for (xv, yv), rows in part.groupby([x, y]):
        i, j = ys.index(yv), xs.index(xv)
        worst, value = _cell(rows, metric)
        grid[i, j] = value
        if worst != "settled":
            ax.text(j, i, LETTER[worst], ha="center", va="center", color="white", fontsize=10, fontweight="bold",
                    path_effects=[patheffects.withStroke(linewidth=2, foreground="black")])
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    if np.isfinite(grid).any():
        fig.colorbar(im, ax=ax, label=metric)
    ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(len(ys)), [_label(v) for v in ys], fontsize=7)
    ax.set_xlabel(x)
    ax.set_ylabel(y)


def _lines(ax, part, x, metric) -> None:
    xs = levels(part[x])
    numeric = all(isinstance(v, (int, float)) for v in xs)
    pos = {v: (float(v) if numeric else i) for i, v in enumerate(xs)}
    pts = [(pos[xv], *_cell(rows, metric)) for xv, rows in part.groupby(x)]
    pts.sort()
    ax.plot([p[0] for p in pts], [p[2] for p in pts], "-", color="0.6")  # broken where there is no value
    for outcome, mk in MARKER.items():
        sel = [p for p in pts if p[1] == outcome and np.isfinite(p[2])]
        if sel:
            ax.plot([p[0] for p in sel], [p[2] for p in sel], mk, label=outcome, markersize=7)
    if any(not np.isfinite(p[2]) for p in pts):
        _no_value_band(ax, pts, metric)
    if not numeric:
        ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=45, ha="right", fontsize=7)
    ax.set_xlabel(x)
    ax.set_ylabel(metric)
    ax.legend(fontsize=7)


def _no_value_band(ax, pts, metric) -> None:
    """The points without a value of the metric, in a band of their own above the values (the top of the
    panel, over a dashed line, its only tick "none"): hollow markers of their outcome, never at a value."""
    lo, hi = ax.get_ylim()
    ticks = [t for t in ax.get_yticks() if lo <= t <= hi] if any(np.isfinite(p[2]) for p in pts) else []
    ax.set_ylim(lo, lo + (hi - lo) / NO_VALUE_BAND)  # the values keep the lower part of the height
    ax.set_yticks(ticks)
    band = ax.get_xaxis_transform()  # x in data, y in the panel's height
    ax.plot([0.0, 1.0], [NO_VALUE_BAND] * 2, "--", color="0.6", lw=0.8, transform=ax.transAxes)
    ax.text(-0.015, NO_VALUE_Y, "none", transform=ax.transAxes, ha="right", va="center", fontsize=8)  # as a tick
    for outcome, mk in MARKER.items():
        none = [p[0] for p in pts if p[1] == outcome and not np.isfinite(p[2])]
        if none:
            ax.plot(none, [NO_VALUE_Y] * len(none), mk, transform=band, markersize=7, markerfacecolor="none",
                    label=f"{outcome.replace('_', ' ')}: no {metric}")


def _label(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)

"""``vtav sweep table``: a summary of the results, per map and controller: the runs, their outcomes, the median
settling time and adaptive gain, and the most common errors."""

from __future__ import annotations

from vtav.sweep.plot import RANK, outcomes


def table(df) -> str:
    """``vtav sweep table``: per map and controller the runs, their outcomes and the medians of the metrics."""
    if df.empty:
        return "no results yet"
    df = df.assign(_outcome=outcomes(df))
    head = f"{'map':12s} {'controller':10s} {'runs':>5s} " + " ".join(f"{o:>11s}" for o in RANK) + \
        f" {'settling s':>10s} {'K max':>8s}"
    lines = [head]
    for (m, c), rows in df.groupby(["map", "controller"]):
        counts = " ".join(f"{int((rows['_outcome'] == o).sum()):>11d}" for o in RANK)
        st = rows["settling_time_s"].dropna()
        k = rows[["gain_max.roll", "gain_max.pitch"]].max(axis=1).dropna() if "gain_max.roll" in rows else []
        settling = f"{st.median():.3g}" if len(st) else "-"
        kmax = f"{k.median():.0f}" if len(k) else "-"
        lines.append(f"{(m or '-'):12s} {c:10s} {len(rows):>5d} {counts} {settling:>10s} {kmax:>8s}")
    errs = df[df["error"].notna()]
    if len(errs):
        lines.append("")
        lines.append(f"errors ({len(errs)}):")
        for reason, n in errs["error"].map(lambda e: e.splitlines()[0][:140]).value_counts().head(8).items():
            lines.append(f"  {n} x {reason}")
    return "\n".join(lines)

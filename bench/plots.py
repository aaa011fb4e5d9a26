"""The report's figures as PNG bytes (matplotlib's object API on the Agg canvas: no pyplot, no GUI)."""

from __future__ import annotations

import io
import math
from typing import Any, Mapping, Sequence

PRECISION_COLOURS = {"fp32": "#1f77b4", "fp16": "#2ca02c", "int8": "#d62728"}
KIND_MARKERS = {"edgegrasp": "o", "peer": "s"}
_OTHER = "#7f7f7f"


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110, layout="constrained")
    return fig


def _png(fig) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def scatter(points: Sequence[Mapping[str, Any]], x: str, y: str, xlabel: str, ylabel: str, title: str,
            logx: bool = False) -> bytes:
    """One point per model row: {"label", "precision", "kind", x: ..., y: ...}; rows lacking x or y are skipped."""
    fig = _figure(6.4, 4.2)
    ax = fig.add_subplot()
    seen: set[tuple[str, str]] = set()
    good = [p for p in points if _finite(p.get(x)) and _finite(p.get(y))]
    at: dict[tuple[float, float], list[str]] = {}
    for p in good:
        prec, kind = p.get("precision", ""), p.get("kind", "edgegrasp")
        key = (prec, kind)
        lab = f"{prec} ({'peer' if kind == 'peer' else 'edgegrasp'})"
        ax.scatter([p[x]], [p[y]], c=PRECISION_COLOURS.get(prec, _OTHER), marker=KIND_MARKERS.get(kind, "^"),
                   s=55, edgecolors="black", linewidths=0.5, label=None if key in seen else lab, zorder=3)
        seen.add(key)
        at.setdefault((round(float(p[x]), 6), round(float(p[y]), 6)), []).append(
            (str(p.get("family", p["label"])), str(prec)))
    if good:
        ax.margins(x=0.25, y=0.2)
        if logx and min(p[x] for p in good) > 0:
            ax.set_xscale("log")
        ax.autoscale_view()
    _label_points(ax, at, logx)
    if not good:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes, color=_OTHER)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    ax.grid(True, alpha=0.3)
    if seen:
        ax.legend(fontsize=8, loc="best")
    return _png(fig)


def _label_points(ax, at: Mapping[tuple[float, float], list[tuple[str, str]]], logx: bool) -> None:
    """One label per spot ("family fp32/int8" per line), nudged down where it would overlap an earlier one."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()

    def frac(px: float, py: float) -> tuple[float, float]:
        if logx and px > 0 and x0 > 0:
            fx = (math.log(px) - math.log(x0)) / max(math.log(x1) - math.log(x0), 1e-12)
        else:
            fx = (px - x0) / max(x1 - x0, 1e-12)
        return fx, (py - y0) / max(y1 - y0, 1e-12)

    placed: list[tuple[float, float, int]] = []  # label anchor (axes fraction) and its line count
    for (px, py), items in sorted(at.items(), key=lambda kv: (-kv[0][1], kv[0][0])):
        fams: dict[str, list[str]] = {}
        for fam, prec in items:
            fams.setdefault(fam, []).append(prec)
        lines = [f"{fam} {'/'.join(precs)}" for fam, precs in fams.items()]
        fx, fy = frac(px, py)
        line_h = 0.045  # one 7 pt line in axes fraction (about)
        shift = 0
        while any(abs(fx - ax_) < 0.3 and abs((fy - shift * line_h) - ay) < line_h * max(n, len(lines))
                  for ax_, ay, n in placed) and shift < 12:
            shift += 1
        placed.append((fx, fy - shift * line_h, len(lines)))
        ax.annotate("\n".join(lines), (px, py), textcoords="offset points", xytext=(6, 3 - shift * 10), fontsize=7,
                    va="bottom", arrowprops={"arrowstyle": "-", "lw": 0.4, "color": _OTHER} if shift else None)


def pr_curves(curves: Mapping[str, Mapping[str, Sequence[float]]], title: str, aps: Mapping[str, float] | None = None
              ) -> bytes:
    """Small multiples: one precision-recall curve (IoU 0.5) per class."""
    names = list(curves)
    n = max(1, len(names))
    cols = min(5, n)
    rows = int(math.ceil(n / cols))
    fig = _figure(2.3 * cols + 0.4, 2.0 * rows + 0.6)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True)
    for i, ax in enumerate(axes.flat):
        if i >= len(names):
            ax.set_visible(False)
            continue
        name = names[i]
        c = curves[name]
        ax.plot(c["recall"], c["precision"], color=PRECISION_COLOURS["fp32"], lw=1.5)
        ax.fill_between(c["recall"], c["precision"], alpha=0.15, color=PRECISION_COLOURS["fp32"])
        ap = (aps or {}).get(name)
        ax.set_title(f"{name}" + (f"  AP50 {ap:.3f}" if _finite(ap) else ""), fontsize=8)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
    if not names:
        axes.flat[0].set_visible(True)
        axes.flat[0].text(0.5, 0.5, "no classes with ground truth", ha="center", va="center")
    fig.suptitle(title, fontsize=11)
    fig.supxlabel("recall", fontsize=9)
    fig.supylabel("precision", fontsize=9)
    return _png(fig)


def robustness_bars(conditions: Sequence[str], series: Mapping[str, Sequence[float | None]], ylabel: str,
                    title: str) -> bytes:
    """Grouped bars: one group per condition, one bar per model."""
    fig = _figure(min(10.0, max(6.4, 0.5 * len(conditions) + 2.0)), 4.0)
    ax = fig.add_subplot()
    k = max(1, len(series))
    width = 0.8 / k
    for j, (label, vals) in enumerate(series.items()):
        xs = [i + (j - (k - 1) / 2) * width for i in range(len(conditions))]
        ys = [v if _finite(v) else 0.0 for v in vals]
        ax.bar(xs, ys, width=width, label=label)
    ax.set_xticks(range(len(conditions)))
    ax.set_xticklabels(conditions, rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=11)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7.5, loc="lower left")
    return _png(fig)


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(float(v))


__all__ = ["pr_curves", "robustness_bars", "scatter"]

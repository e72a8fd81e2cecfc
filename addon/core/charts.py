"""Charts for `dualpose table` (Table 1, the sensor-scarcity study of Fig. 8) and training curves."""
import math
import pathlib

from ..blender.font import CAP, draw_text
from ..blender.plot import COLORS, INK, Axes, Canvas, legend, nice_limits, title

MEASURED, RECON, PAPER = COLORS[0], COLORS[2], (0.6, 0.6, 0.6)


def _limits(values, floor_zero=False):
    values = [v for v in values if v is not None] or [0.0, 1.0]
    lo, hi = min(values), max(values)
    pad = (hi - lo) * 0.1 or abs(hi) * 0.1 or 1.0
    ticks = nice_limits(0.0 if floor_zero else lo - pad, hi + pad)
    return (ticks[0], ticks[-1]), ticks


def _grouped(canvas, box, rows, bars, ylabel, panel_title):
    """One group of bars per row; bars = [(key, err_key or None, color)], a missing value leaves a gap."""
    top = [r[k] + (r.get(e) or 0) for r in rows for k, e, _ in bars if r.get(k) is not None]
    ylim, ticks = _limits(top, floor_zero=True)
    ylim = (ylim[0], ylim[1] * 1.08)   # headroom for the value labels
    width = 0.8 / len(bars)
    xt = [(i, r["model"]) for i, r in enumerate(rows)]
    ax = Axes(canvas, box, (-0.6, len(rows) - 0.4), ylim, xticks=xt, yticks=ticks, title=panel_title, ylabel=ylabel,
              grid=False)
    for i, r in enumerate(rows):
        for j, (key, err, color) in enumerate(bars):
            v = r.get(key)
            if v is None:
                draw_text(canvas, ax.x(i - 0.4 + (j + 0.5) * width), ax.y(0) - CAP - 6, "n/a", INK, 1, "center")
                continue
            xa = i - 0.4 + j * width
            ax.bar(xa + 0.01, xa + width - 0.01, v, color, err=r.get(err), label=f"{v:.1f}")
    return ax


def table_charts(result, png_path):
    """Table 1 as grouped bars at png_path, and Fig. 8 (sensor scarcity) at <stem>-scarcity.png."""
    png_path = pathlib.Path(png_path)
    rows = [r for r in result["rows"] if r["sensors"] == 6]
    canvas = Canvas(1200, 900)
    title(canvas, "Table 1: joint position error (mm)")
    legend(canvas, [("measured prediction mm (+-std)", MEASURED), ("measured reconstruction mm", RECON),
                    ("paper error mm", PAPER)], 1180, 52, across=True)
    _grouped(canvas, (110, 110, 1180, 520), rows,
             [("prediction_mm", "std_mm", MEASURED), ("reconstruction_mm", None, RECON),
              ("paper_error_mm", "paper_std_mm", PAPER)], "error mm", None)
    _grouped(canvas, (110, 640, 1180, 830), rows,
             [("inference_ms", None, MEASURED), ("paper_inference_ms", None, PAPER)], "ms",
             "inference ms per frame: measured on 2 CPU threads (blue) vs paper V100 (grey)")
    paths = [canvas.save(png_path)]
    paths.append(scarcity_chart(result, png_path.with_name(f"{png_path.stem}-scarcity.png")))
    return paths


def scarcity_chart(result, png_path):
    """Like Fig. 8: BiRNN error against sensor count, with the 6-sensor attention models as references."""
    birnn = sorted((r for r in result["rows"] if r["arch"] == "birnn"), key=lambda r: r["sensors"])
    dual = sorted((r for r in result["rows"] if r["arch"] == "dual" and r["sensors"] == 6), key=lambda r: r["layers"])
    ylim, ticks = _limits([r["prediction_mm"] for r in birnn + dual])
    canvas = Canvas(1000, 640)
    title(canvas, "Sensor scarcity vs attention layers")
    ax = Axes(canvas, (110, 70, 970, 560), (5, 13), ylim, xticks=[6, 8, 10, 12], yticks=ticks,
              xlabel="sensors", ylabel="prediction error mm")
    items = []
    for k, r in enumerate(dual):
        color = COLORS[(k + 1) % len(COLORS)]
        ax.hline(r["prediction_mm"], color)
        ax.c.disc(ax.x(6), ax.y(r["prediction_mm"]), 6, color)
        items.append((f"DA-{r['layers']}, 6 sensors: {r['prediction_mm']:.1f}", color, "dash"))
    if birnn:
        ax.plot([r["sensors"] for r in birnn], [r["prediction_mm"] for r in birnn], COLORS[0], 3, markers=6)
        for r in birnn:
            draw_text(canvas, ax.x(r["sensors"]) + 10, ax.y(r["prediction_mm"]) - 20, f"{r['prediction_mm']:.1f}",
                      COLORS[0], 2)
        items.insert(0, ("BiRNN", COLORS[0], "marker"))
    if items:
        legend(canvas, items, 962, 78)
    return canvas.save(png_path)


def training_curve(history, png_path):
    """Train and validation RMS error (sqrt of the m^2 losses, in mm) per epoch."""
    epochs = [h["epoch"] for h in history]
    curves = [(key, [math.sqrt(max(h[key], 0.0)) * 1000 for h in history], c)
              for key, c in (("train", COLORS[0]), ("val", COLORS[1]))]
    ylim, ticks = _limits([v for _, ys, _ in curves for v in ys], floor_zero=True)
    xlim = (min(epochs, default=0) - 0.5, max(epochs, default=1) + 0.5)
    step = max(1, math.ceil(len(epochs) / 10))
    canvas = Canvas(900, 560)
    title(canvas, "Training curve")
    ax = Axes(canvas, (110, 70, 870, 480), xlim, ylim, xticks=epochs[::step], yticks=ticks,
              xlabel="epoch", ylabel="RMS error mm")
    for _, ys, c in curves:
        ax.plot(epochs, ys, c, 3, markers=5)
    legend(canvas, [(k, c, "marker") for k, _, c in curves], 862, 78)
    return canvas.save(png_path)

"""Charts as SVG with real text: Table 1, the sensor-scarcity study (Fig. 8), training curves, IMU streams.

Pure python: xml.etree builds the document and escapes the text. Every data mark carries
``class`` (bar, err, series, ref) and ``data-value`` / ``data-label``, so the numbers can be
checked, or read back, without rasterising. Each chart takes a path and writes SVG: a name
not ending in .svg (``table1.png``) becomes the .svg beside it; the path written is returned.
"""
import math
import pathlib
import xml.etree.ElementTree as ET

from ...model.base import rotations
from ...model.base.constants import RATE
from ...model.base.dataset import ACC, GYRO, ROT

COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
INK, GREY, GRID, FACE = "#1a1a1a", "#737373", "#e0e0e0", "#f9f9f9"
MEASURED, RECON, PAPER = COLORS[0], COLORS[2], "#999999"
FONT = "DejaVu Sans, Helvetica, Arial, sans-serif"
SVG_NS = "http://www.w3.org/2000/svg"


def svg_path(path):
    """The path a chart is written to: path itself if it ends in .svg, else the .svg beside it."""
    path = pathlib.Path(path)
    return path if path.suffix.lower() == ".svg" else path.with_suffix(".svg")


def _num(v):
    """Short coordinates keep the files small; 0.1 px is below what a screen shows."""
    s = f"{v:.1f}"
    return s[:-2] if s.endswith(".0") else s


def text_width(text, size):
    """Rough width of sans-serif text (no font metrics without a renderer), for laying out legends."""
    return 0.58 * size * len(text)


class Svg:
    def __init__(self, width, height):
        self.w, self.h = width, height
        self.root = ET.Element("svg", {"xmlns": SVG_NS, "width": str(width), "height": str(height),
                                       "viewBox": f"0 0 {width} {height}", "font-family": FONT})
        self.add("rect", width="100%", height="100%", fill="white")

    def add(self, tag, text=None, **attrs):
        """An element; keyword names map class_ -> class and data_value -> data-value."""
        el = ET.SubElement(self.root, tag, {k.rstrip("_").replace("_", "-"): _num(v) if isinstance(v, float) else str(v)
                                            for k, v in attrs.items() if v is not None})
        if text is not None:
            el.text = text
        return el

    def rect(self, x0, y0, x1, y1, fill, **attrs):
        return self.add("rect", x=float(min(x0, x1)), y=float(min(y0, y1)), width=float(abs(x1 - x0)),
                        height=float(abs(y1 - y0)), fill=fill, **attrs)

    def line(self, x0, y0, x1, y1, stroke, width=1, **attrs):
        return self.add("line", x1=float(x0), y1=float(y0), x2=float(x1), y2=float(y1), stroke=stroke,
                        stroke_width=width, **attrs)

    def polyline(self, xs, ys, stroke, width=1, **attrs):
        points = " ".join(f"{_num(x)},{_num(y)}" for x, y in zip(xs, ys, strict=True))
        return self.add("polyline", points=points, fill="none", stroke=stroke, stroke_width=width,
                        stroke_linejoin="round", **attrs)

    def circle(self, x, y, r, fill, **attrs):
        return self.add("circle", cx=float(x), cy=float(y), r=r, fill=fill, **attrs)

    def text(self, x, y, text, size=13, anchor="start", fill=INK, rotate=False, weight=None, **attrs):
        """Text with its baseline at y (rotate: reads upwards, centred on (x, y))."""
        return self.add("text", text, x=float(x), y=float(y), font_size=size, text_anchor=anchor, fill=fill,
                        font_weight=weight, transform=f"rotate(-90 {_num(x)} {_num(y)})" if rotate else None, **attrs)

    def tostring(self):
        """The document as text (what ``save`` writes)."""
        ET.indent(self.root)
        return ET.tostring(self.root, encoding="unicode", xml_declaration=True) + "\n"

    def save(self, path):
        path = svg_path(path)
        ET.indent(self.root)
        ET.ElementTree(self.root).write(path, encoding="utf-8", xml_declaration=True)
        return path


def nice_ticks(lo, hi, count=6):
    """Round tick values (steps of 1, 2 or 5 x 10^k) covering [lo, hi]."""
    if hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(count - 1, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9)
    return [round(k * step, 10) for k in range(first, int(math.floor(hi / step + 1e-9)) + 1)]


def nice_limits(lo, hi, count=6):
    """Round ticks that enclose [lo, hi]; the first and last are the axis limits."""
    inner = nice_ticks(lo, hi, count)
    step = inner[1] - inner[0] if len(inner) > 1 else 1.0
    first, last = math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9)
    return [round(k * step, 10) for k in range(first, max(last, first + 1) + 1)]


def fmt(v):
    """Short tick label: no trailing zeros, at most 3 significant decimals; a real minus sign."""
    if v == 0:
        return "0"
    s = f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}" if abs(v) >= 0.01 else f"{v:.1e}"
    return s.replace("-", "\u2212")


def title(svg, text, y=30, size=22):
    svg.text(svg.w / 2, y, text, size, "middle", weight="bold", class_="title")


def legend(svg, items, x, y, size=13, anchor="right", across=False):
    """Boxed legend of (label, color[, "box"|"line"|"dash"|"marker"]); (x, y) is its top-right or top-left corner."""
    lh, key = size * 1.6, size * 2.2
    widths = [text_width(t[0], size) + key for t in items]
    w = (sum(widths) + 12 * (len(items) - 1) if across else max(widths)) + 16
    h = lh * (1 if across else len(items)) + 8
    x0 = x - w if anchor == "right" else x
    svg.rect(x0, y, x0 + w, y + h, "white", stroke="#bfbfbf", class_="legend")
    cx = x0 + 8
    for i, (label, color, *style) in enumerate(items):
        cy = y + 4 + (0 if across else i * lh) + lh / 2
        kind = style[0] if style else "box"
        if kind == "box":
            svg.rect(cx, cy - size * 0.4, cx + size * 0.8, cy + size * 0.4, color)
        else:
            svg.line(cx, cy, cx + size * 1.6, cy, color, 2, stroke_dasharray="6 4" if kind == "dash" else None)
            if kind == "marker":
                svg.circle(cx + size * 0.8, cy, 4, color)
        svg.text(cx + key, cy + size * 0.35, label, size)
        cx += widths[i] + 12 if across else 0


class Axes:
    """A plot area in box (x0, y0, x1, y1) mapping data limits to SVG units, with ticks, labels and grid.

    xticks / yticks: None for round values, a list of numbers, or a list of (value, label) pairs.
    """

    def __init__(self, svg, box, xlim, ylim, xticks=None, yticks=None, title=None, xlabel=None, ylabel=None,
                 size=13, grid=True, xtick_labels=True):
        self.svg, self.box, self.xlim, self.ylim, self.size = svg, box, xlim, ylim, size
        x0, y0, x1, y1 = box
        svg.rect(x0, y0, x1, y1, FACE)
        ylabels = self._ticks(yticks, ylim)
        for v, label in ylabels:
            py = self.y(v)
            if grid:
                svg.line(x0, py, x1, py, GRID)
            svg.line(x0 - 4, py, x0, py, INK)
            svg.text(x0 - 7, py + size * 0.35, label, size, "end", class_="tick")
        for v, label in self._ticks(xticks, xlim):
            px = self.x(v)
            if grid:
                svg.line(px, y0, px, y1, GRID)
            svg.line(px, y1, px, y1 + 4, INK)
            if xtick_labels:
                svg.text(px, y1 + 6 + size, label, size, "middle", class_="tick")
        svg.rect(x0, y0, x1, y1, "none", stroke=GREY)
        if title:
            svg.text((x0 + x1) / 2, y0 - 10, title, size + 1, "middle", class_="axes-title")
        if xlabel:
            svg.text((x0 + x1) / 2, y1 + 12 + 2.2 * size, xlabel, size, "middle", class_="xlabel")
        if ylabel:
            widest = max((text_width(lab, size) for _, lab in ylabels), default=0)
            svg.text(x0 - widest - 14, (y0 + y1) / 2, ylabel, size, "middle", rotate=True, class_="ylabel")

    def _ticks(self, ticks, lim):
        ticks = nice_ticks(*lim) if ticks is None else ticks
        return [t if isinstance(t, tuple) else (t, fmt(t)) for t in ticks]

    def x(self, v):
        x0, _, x1, _ = self.box
        return x0 + (x1 - x0) * (v - self.xlim[0]) / ((self.xlim[1] - self.xlim[0]) or 1.0)

    def y(self, v):
        _, y0, _, y1 = self.box
        return y1 - (y1 - y0) * (v - self.ylim[0]) / ((self.ylim[1] - self.ylim[0]) or 1.0)

    def plot(self, xs, ys, color, width=2, markers=0, label=None):
        px, py = [self.x(v) for v in xs], [self.y(v) for v in ys]
        line = self.svg.polyline(px, py, color, width, class_="series", data_label=label)
        for a, b in zip(px, py, strict=True) if markers else ():
            self.svg.circle(a, b, markers, color)
        return line

    def hline(self, v, color, width=2, dash=True, label=None):
        return self.svg.line(self.box[0], self.y(v), self.box[2], self.y(v), color, width, class_="ref",
                             stroke_dasharray="8 6" if dash else None, data_value=repr(float(v)), data_label=label)

    def bar(self, xa, xb, v, color, err=None, label=None, series=None):
        """A bar from 0 to v between data x xa..xb, with an optional ±err whisker and value label on top."""
        top, base = self.y(v), self.y(max(self.ylim[0], 0))
        self.svg.rect(self.x(xa), top, self.x(xb), base, color, class_="bar", data_value=repr(float(v)),
                      data_series=series)
        cx = (self.x(xa) + self.x(xb)) / 2
        if err:
            lo, hi = self.y(max(v - err, self.ylim[0])), self.y(min(v + err, self.ylim[1]))
            self.svg.polyline([cx - 4, cx + 4, cx, cx, cx - 4, cx + 4], [lo, lo, lo, hi, hi, hi], INK, 1.5,
                              class_="err", data_value=repr(float(err)))
        if label:
            above = self.y(min(v + (err or 0), self.ylim[1]))
            self.svg.text(cx, above - 5, label, self.size - 3, "middle", class_="value")


def _limits(values, floor_zero=False):
    values = [v for v in values if v is not None] or [0.0, 1.0]
    lo, hi = min(values), max(values)
    pad = (hi - lo) * 0.1 or abs(hi) * 0.1 or 1.0
    ticks = nice_limits(0.0 if floor_zero else lo - pad, hi + pad)
    return (ticks[0], ticks[-1]), ticks


def _grouped(svg, box, rows, bars, ylabel, panel_title):
    """One group of bars per row; bars = [(key, err_key or None, color)], a missing value leaves "n/a"."""
    top = [r[k] + (r.get(e) or 0) for r in rows for k, e, _ in bars if r.get(k) is not None]
    ylim, ticks = _limits(top, floor_zero=True)
    ylim = (ylim[0], ylim[1] * 1.08)   # headroom for the value labels
    width = 0.8 / len(bars)
    xt = [(i, r["model"]) for i, r in enumerate(rows)]
    ax = Axes(svg, box, (-0.6, len(rows) - 0.4), ylim, xticks=xt, yticks=ticks, title=panel_title, ylabel=ylabel,
              grid=False)
    for i, r in enumerate(rows):
        for j, (key, err, color) in enumerate(bars):
            v = r.get(key)
            if v is None:
                svg.text(ax.x(i - 0.4 + (j + 0.5) * width), ax.y(0) - 6, "n/a", 10, "middle", class_="missing")
                continue
            xa = i - 0.4 + j * width
            ax.bar(xa + 0.01, xa + width - 0.01, v, color, err=r.get(err), label=f"{v:.1f}", series=key)
    return ax


def table_charts(result, path):
    """Table 1 as grouped bars at path, and Fig. 8 (sensor scarcity) at <stem>-scarcity.svg; returns both paths."""
    path = svg_path(path)
    rows = [r for r in result["rows"] if r["sensors"] == 6]
    svg = Svg(1200, 900)
    title(svg, "Table 1: joint position error (mm)")
    legend(svg, [("measured prediction mm (± std)", MEASURED), ("measured reconstruction mm", RECON),
                 ("paper error mm (± std)", PAPER)], 1180, 48, across=True)
    _grouped(svg, (110, 110, 1180, 520), rows,
             [("prediction_mm", "std_mm", MEASURED), ("reconstruction_mm", None, RECON),
              ("paper_error_mm", "paper_std_mm", PAPER)], "error mm", None)
    _grouped(svg, (110, 640, 1180, 830), rows,
             [("inference_ms", None, MEASURED), ("paper_inference_ms", None, PAPER)], "ms",
             "inference ms per frame: measured on 2 CPU threads (blue) vs paper V100 (grey)")
    return [svg.save(path), scarcity_chart(result, path.with_name(f"{path.stem}-scarcity.svg"))]


def scarcity_chart(result, path):
    """Like Fig. 8: BiRNN error against sensor count, with the 6-sensor attention models as references."""
    birnn = sorted((r for r in result["rows"] if r["arch"] == "birnn"), key=lambda r: r["sensors"])
    dual = sorted((r for r in result["rows"] if r["arch"] == "dual" and r["sensors"] == 6), key=lambda r: r["layers"])
    ylim, ticks = _limits([r["prediction_mm"] for r in birnn + dual])
    svg = Svg(1000, 640)
    title(svg, "Sensor scarcity vs attention layers")
    ax = Axes(svg, (110, 70, 970, 560), (5, 13), ylim, xticks=[6, 8, 10, 12], yticks=ticks,
              xlabel="sensors", ylabel="prediction error mm")
    items = []
    for k, r in enumerate(dual):
        color = COLORS[(k + 1) % len(COLORS)]
        ax.hline(r["prediction_mm"], color, label=f"DA-{r['layers']}")
        svg.circle(ax.x(6), ax.y(r["prediction_mm"]), 6, color)
        items.append((f"DA-{r['layers']}, 6 sensors: {r['prediction_mm']:.1f}", color, "dash"))
    if birnn:
        ax.plot([r["sensors"] for r in birnn], [r["prediction_mm"] for r in birnn], COLORS[0], 3, markers=6,
                label="BiRNN")
        for r in birnn:
            svg.text(ax.x(r["sensors"]) + 10, ax.y(r["prediction_mm"]) - 10, f"{r['prediction_mm']:.1f}", 15,
                     fill=COLORS[0], class_="value", stroke="white", stroke_width=4, paint_order="stroke")
        items.insert(0, ("BiRNN", COLORS[0], "marker"))
    if items:
        legend(svg, items, 962, 78)
    return svg.save(path)


def streams(clip, path, width=1400, height=1000, points=500):
    """Each sensor's |a|, |ω| and orientation angles against time (one row per sensor, labelled)."""
    imu = clip["imu"]
    t, n = imu.shape[:2]
    fps = float(clip.get("fps") or RATE)
    sites = list(clip.get("sites") or [f"sensor {i}" for i in range(n)])
    step = max(1, math.ceil(t / points))   # more points than pixels only makes the file bigger
    imu = imu[::step]
    seconds = (t - 1) / fps
    svg = Svg(width, height)
    title(svg, f"IMU streams: {n} sensors, {seconds:.1f} s at {fps:g} Hz", 28)
    rows = min(n, 6)
    left, right, top, bottom = 140, 16, 76, 70
    rh = (height - top - bottom) / rows
    cw = (width - left - right) / 3
    columns = ("|a| m/s²", "|ω| rad/s", "angles rad")
    times = [k * step / fps for k in range(imu.shape[0])]
    for i in range(rows):
        acc = imu[:, i, ACC].norm(dim=-1)
        gyro = imu[:, i, GYRO].norm(dim=-1)
        ang = rotations.matrix_to_euler_zyx(imu[:, i, ROT].reshape(-1, 3, 3))
        y0, y1 = top + i * rh + 6, top + (i + 1) * rh - 10
        svg.text(12, (y0 + y1) / 2 + 5, sites[i].replace("_", " "), 14, class_="site")
        for j, series in enumerate(([acc], [gyro], list(ang.T))):
            x0, x1 = left + j * cw + 84, left + (j + 1) * cw - 8
            lo, hi = min(float(s.min()) for s in series), max(float(s.max()) for s in series)
            last = i == rows - 1
            ax = Axes(svg, (x0, y0, x1, y1), (0.0, seconds), (lo, hi), yticks=[lo, hi],
                      title=columns[j] if i == 0 else None, xlabel="time s" if last else None, xtick_labels=last,
                      size=12)
            cols = COLORS[:3] if j == 2 else [COLORS[i]]
            for k, (s, c) in enumerate(zip(series, cols, strict=True)):
                label = f"{sites[i]} {('acc', 'gyro', 'angle')[j]}" + (f" {'xyz'[k]}" if j == 2 else "")
                ax.plot(times, s.tolist(), c, width=1, label=label)
    legend(svg, [("x roll", COLORS[0], "line"), ("y pitch", COLORS[1], "line"), ("z yaw", COLORS[2], "line")],
           width - right, 8, across=True)
    return svg.save(path)


def power_fit(xs, ys):
    """(a, b) of y = a·x^-b by least squares in log-log (the usual shape of a learning curve)."""
    lx, ly = [math.log(x) for x in xs], [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    slope = sum((a - mx) * (b - my) for a, b in zip(lx, ly, strict=True)) / sum((a - mx) ** 2 for a in lx)
    return math.exp(my - slope * mx), -slope


def minutes_for(fit, target):
    """Training minutes at which the fitted curve reaches ``target`` (inf if it never falls)."""
    a, b = fit
    return (a / target) ** (1 / b) if b > 0 else math.inf


def learning_curve(rows, path, targets=(45.0, 55.0)):
    """Error against training minutes: one series per metric, each point the mean of its seeds with a
    ±spread whisker, the power-law fit drawn out to where it meets the targets."""
    metrics = (("reconstruction_mm", "reconstruction", COLORS[0]), ("prediction_mm", "prediction", COLORS[1]))
    fits = {m: power_fit([r["minutes"] for r in rows], [r[m] for r in rows]) for m, _, _ in metrics}
    reach = {m: {t: minutes_for(fits[m], t) for t in targets} for m in fits}
    # out to where a target is met, up to 10x the data there is
    far = max([r["minutes"] for r in rows] + [v for d in reach.values() for v in d.values()
                                               if v < 10 * max(r["minutes"] for r in rows)])
    xticks = nice_limits(0, far * 1.05)
    xlim = (xticks[0], xticks[-1])
    ys = [r[m] for r in rows for m, _, _ in metrics] + list(targets)
    ylim, ticks = _limits(ys, floor_zero=True)
    svg = Svg(1000, 640)
    title(svg, "Validation error against training minutes (macro over motion kinds)")
    ax = Axes(svg, (110, 70, 970, 560), xlim, ylim, xticks=xticks, yticks=ticks,
              xlabel="minutes of training motion", ylabel="error mm")
    items = []
    for m, label, color in metrics:
        xs = [r["minutes"] for r in rows]
        ax.plot(xs, [r[m] for r in rows], color, 3, markers=6, label=label)
        for r in rows:
            spread = r.get(m.replace("_mm", "_spread"), 0.0)
            if spread:
                svg.line(ax.x(r["minutes"]), ax.y(r[m] - spread), ax.x(r["minutes"]), ax.y(r[m] + spread), color, 2)
        a, b = fits[m]
        grid = [xs[0] + (xlim[1] - xs[0]) * k / 40 for k in range(41)]
        ax.plot(grid, [a * g ** -b for g in grid], color, 1, label=f"{label} fit")
        items.append((f"{label}: {a:.0f}·min^-{b:.2f}", color, "marker"))
    for t in targets:
        ax.hline(t, GREY, 1, label=f"{t:g} mm")
        svg.text(ax.box[2] - 6, ax.y(t) - 5, f"{t:g} mm", 12, "end", fill=GREY, class_="ref-label")
    legend(svg, items, 962, 78)
    return svg.save(path), fits, reach

"""PNG charts drawn by hand into a pixel buffer and saved through Blender's image API."""
import math

import bpy
import torch

from ...model import rotations
from .font import CAP, draw_text, draw_text_vertical, text_width

COLORS = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
          (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5))
INK = (0.1, 0.1, 0.1)
GREY = (0.45, 0.45, 0.45)
GRID = (0.88, 0.88, 0.88)


class Canvas:
    def __init__(self, width, height):
        self.w, self.h = width, height
        self.px = torch.ones(height, width, 4)

    def line(self, x0, y0, x1, y1, color, width=1):
        self.polyline([x0, x1], [y0, y1], color, width)

    def polyline(self, xs, ys, color, width=1):
        """All segments rasterised at once: one dot per pixel step along each."""
        if len(xs) < 2:
            return
        x, y = torch.tensor(xs, dtype=torch.float64), torch.tensor(ys, dtype=torch.float64)
        dx, dy = x[1:] - x[:-1], y[1:] - y[:-1]
        n = torch.maximum(dx.abs(), dy.abs()).ceil().long() + 1
        seg = torch.repeat_interleave(torch.arange(n.shape[0]), n)
        t = (torch.arange(int(n.sum())) - (n.cumsum(0) - n)[seg]) / (n[seg] - 1).clamp(min=1)
        xs, ys = (x[seg] + dx[seg] * t).round().long(), (y[seg] + dy[seg] * t).round().long()
        for ox in range(-(width // 2), width - width // 2):
            for oy in range(-(width // 2), width - width // 2):
                self._dots(xs + ox, ys + oy, color)

    def dashed(self, x0, y0, x1, y1, color, width=1, dash=8):
        n = max(1, int(math.hypot(x1 - x0, y1 - y0) // dash))
        for i in range(0, n, 2):
            a, b = i / n, min(i + 1, n) / n
            self.line(x0 + (x1 - x0) * a, y0 + (y1 - y0) * a, x0 + (x1 - x0) * b, y0 + (y1 - y0) * b, color, width)

    def rect(self, x0, y0, x1, y1, color):
        x0, y0, x1, y1 = (int(round(v)) for v in (x0, y0, x1, y1))
        self.px[max(y0, 0):min(y1, self.h), max(x0, 0):min(x1, self.w), :3] = torch.tensor(color)

    def frame(self, x0, y0, x1, y1, color, width=1):
        self.polyline([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color, width)

    def disc(self, x, y, r, color):
        ys, xs = torch.meshgrid(torch.arange(-r, r + 1), torch.arange(-r, r + 1), indexing="ij")
        ok = xs * xs + ys * ys <= r * r + r
        self._dots(xs[ok] + int(round(x)), ys[ok] + int(round(y)), color)

    def _dots(self, xs, ys, color):
        ok = (xs >= 0) & (xs < self.w) & (ys >= 0) & (ys < self.h)
        self.px[ys[ok], xs[ok], :3] = torch.tensor(color, dtype=self.px.dtype)

    def save(self, path):
        img = bpy.data.images.new("dualpose_plot", self.w, self.h, alpha=True)
        try:
            img.pixels.foreach_set(self.px.flip(0).reshape(-1).tolist())   # Blender rows go bottom-up
            img.filepath_raw = str(path)
            img.file_format = "PNG"
            img.save()
        finally:
            bpy.data.images.remove(img)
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
    """Short tick label: no trailing zeros, at most 3 significant decimals."""
    if v == 0:
        return "0"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}" if abs(v) >= 0.01 else f"{v:.1e}"


def title(canvas, text, y=12, scale=3):
    draw_text(canvas, canvas.w / 2, y, text, INK, scale, anchor="center")


def legend(canvas, items, x, y, scale=2, anchor="right", across=False):
    """Boxed legend of (label, color[, "box"|"line"|"dash"|"marker"]); (x, y) is its top-right or top-left corner."""
    lh, key = (CAP + 5) * scale, 12 * scale
    widths = [text_width(t[0], scale) + key + 8 for t in items]
    w = (sum(widths) + 8 * len(items) if across else max(widths)) + 10
    h = lh * (1 if across else len(items)) + 4 * scale
    x0 = x - w if anchor == "right" else x
    canvas.rect(x0, y, x0 + w, y + h, (1.0, 1.0, 1.0))
    canvas.frame(x0, y, x0 + w, y + h, (0.75, 0.75, 0.75))
    cx = x0 + 6
    for i, (label, color, *style) in enumerate(items):
        cy = y + 2 * scale + (0 if across else i * lh) + lh / 2
        kind = style[0] if style else "box"
        if kind == "box":
            canvas.rect(cx, cy - 4 * scale, cx + 8 * scale, cy + 4 * scale, color)
        elif kind == "dash":
            canvas.dashed(cx, cy, cx + 10 * scale, cy, color, 2, 5)
        else:
            canvas.line(cx, cy, cx + 10 * scale, cy, color, 2)
            if kind == "marker":
                canvas.disc(cx + 5 * scale, cy, 2 * scale, color)
        draw_text(canvas, cx + key, cy - CAP * scale / 2, label, INK, scale)
        cx += widths[i] + 8 if across else 0


class Axes:
    """A plot area in box (x0, y0, x1, y1) mapping data limits to pixels, with ticks, labels and grid.

    xticks / yticks: None for round values, a list of numbers, or a list of (value, label) pairs;
    inside keeps y labels within the box's height, for panels stacked tightly.
    """

    def __init__(self, canvas, box, xlim, ylim, xticks=None, yticks=None, title=None, xlabel=None, ylabel=None,
                 scale=2, grid=True, xtick_labels=True, inside=False):
        self.c, self.box, self.xlim, self.ylim, self.s = canvas, box, xlim, ylim, scale
        x0, y0, x1, y1 = box
        canvas.rect(x0, y0, x1 + 1, y1 + 1, (0.975, 0.975, 0.975))
        th = CAP * scale
        for v, label in self._ticks(yticks, ylim):
            py = self.y(v)
            if grid:
                canvas.line(x0 + 1, py, x1 - 1, py, GRID)
            canvas.line(x0 - 4, py, x0, py, INK)
            ly = min(max(py - th / 2, y0), y1 - th) if inside else py - th / 2   # inside: clear of stacked panels
            draw_text(canvas, x0 - 7, ly, label, INK, scale, "right")
        for v, label in self._ticks(xticks, xlim):
            px = self.x(v)
            if grid:
                canvas.line(px, y0 + 1, px, y1 - 1, GRID)
            canvas.line(px, y1, px, y1 + 4, INK)
            if xtick_labels:
                draw_text(canvas, px, y1 + 8, label, INK, scale, "center")
        canvas.frame(x0, y0, x1, y1, GREY)
        if title:
            draw_text(canvas, (x0 + x1) / 2, y0 - th - 8, title, INK, scale, "center")
        if xlabel:
            draw_text(canvas, (x0 + x1) / 2, y1 + 14 + 2 * th, xlabel, INK, scale, "center")
        if ylabel:
            widest = max((text_width(lab, scale) for _, lab in self._ticks(yticks, ylim)), default=0)
            draw_text_vertical(canvas, x0 - widest - 16 - th, (y0 + y1) / 2, ylabel, INK, scale, "center")

    def _ticks(self, ticks, lim):
        ticks = nice_ticks(*lim) if ticks is None else ticks
        return [t if isinstance(t, tuple) else (t, fmt(t)) for t in ticks]

    def x(self, v):
        x0, _, x1, _ = self.box
        return x0 + (x1 - x0) * (v - self.xlim[0]) / ((self.xlim[1] - self.xlim[0]) or 1.0)

    def y(self, v):
        _, y0, _, y1 = self.box
        return y1 - (y1 - y0) * (v - self.ylim[0]) / ((self.ylim[1] - self.ylim[0]) or 1.0)

    def plot(self, xs, ys, color, width=2, markers=0):
        px, py = [self.x(v) for v in xs], [self.y(v) for v in ys]
        self.c.polyline(px, py, color, width)
        for a, b in zip(px, py, strict=True) if markers else ():
            self.c.disc(a, b, markers, color)

    def hline(self, v, color, width=2, dash=True):
        (self.c.dashed if dash else self.c.line)(self.box[0] + 1, self.y(v), self.box[2] - 1, self.y(v), color, width)

    def bar(self, xa, xb, v, color, err=None, label=None):
        """A bar from 0 to v between data x xa..xb, with an optional +-err whisker and value label on top."""
        top, base = self.y(v), self.y(max(self.ylim[0], 0))
        self.c.rect(self.x(xa), top, self.x(xb), base, color)
        cx = (self.x(xa) + self.x(xb)) / 2
        if err:
            lo, hi = self.y(max(v - err, self.ylim[0])), self.y(min(v + err, self.ylim[1]))
            self.c.line(cx, lo, cx, hi, INK, 2)
            for yy in (lo, hi):
                self.c.line(cx - 4, yy, cx + 4, yy, INK, 2)
        if label:
            above = self.y(min(v + (err or 0), self.ylim[1]))
            draw_text(self.c, cx, above - CAP * self.s - 5, label, INK, max(1, self.s - 1), "center")


def panel(canvas, box, series, colors):
    """Draw series (list of 1-D tensors) into box (x0, y0, x1, y1), scaled to fit; returns (lo, hi)."""
    x0, y0, x1, y1 = box
    canvas.rect(x0, y0, x1, y1, (0.975, 0.975, 0.975))
    lo = min(float(s.min()) for s in series)
    hi = max(float(s.max()) for s in series)
    span = hi - lo or 1.0
    for s, c in zip(series, colors, strict=False):
        n = s.shape[0]
        xs = [x0 + (x1 - x0) * i / max(n - 1, 1) for i in range(n)]
        ys = [y1 - (y1 - y0) * (float(v) - lo) / span for v in s]
        canvas.polyline(xs, ys, c)
    return lo, hi


def streams(clip, path, width=1400, height=1000):
    """Each sensor's |a|, |w| and orientation angles against time (one row per sensor, labelled)."""
    imu = clip["imu"]
    t, n = imu.shape[:2]
    fps = float(clip.get("fps") or 60)
    sites = list(clip.get("sites") or [f"sensor {i}" for i in range(n)])
    step = max(1, t // 600)
    imu = imu[::step]
    seconds = (t - 1) / fps
    canvas = Canvas(width, height)
    title(canvas, f"IMU streams: {n} sensors, {seconds:.1f} s at {fps:g} Hz", 10)
    rows = min(n, 6)
    left, right, top, bottom = 140, 16, 76, 70
    rh = (height - top - bottom) / rows
    cw = (width - left - right) / 3
    columns = ("|a| m/s^2", "|w| rad/s", "angles rad")
    for i in range(rows):
        acc = imu[:, i, 9:12].norm(dim=-1)
        gyro = imu[:, i, 12:15].norm(dim=-1)
        ang = rotations.matrix_to_euler_zyx(imu[:, i, :9].reshape(-1, 3, 3))
        y0, y1 = top + i * rh + 6, top + (i + 1) * rh - 10
        draw_text(canvas, 12, (y0 + y1) / 2 - CAP, sites[i].replace("_", " "), INK, 2)
        for j, series in enumerate(([acc], [gyro], list(ang.T))):
            x0, x1 = left + j * cw + 84, left + (j + 1) * cw - 8
            lo, hi = min(float(s.min()) for s in series), max(float(s.max()) for s in series)
            last = i == rows - 1
            ax = Axes(canvas, (x0, y0, x1, y1), (0.0, seconds), (lo, hi), yticks=[lo, hi],
                      title=columns[j] if i == 0 else None, xlabel="time s" if last else None, xtick_labels=last,
                      inside=True)
            cols = COLORS[:3] if j == 2 else [COLORS[i]]
            for s, c in zip(series, cols, strict=True):
                ax.plot([k * step / fps for k in range(s.shape[0])], s.tolist(), c, width=1)
    legend(canvas, [("x roll", COLORS[0], "line"), ("y pitch", COLORS[1], "line"), ("z yaw", COLORS[2], "line")],
           width - right, 8, across=True)
    return canvas.save(path)

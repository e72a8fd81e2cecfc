"""PNG charts drawn by hand into a pixel buffer and saved through Blender's image API."""
import bpy
import torch

from ..model import rotations

COLORS = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
          (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5))


class Canvas:
    def __init__(self, width, height):
        self.w, self.h = width, height
        self.px = torch.ones(height, width, 4)

    def line(self, x0, y0, x1, y1, color, width=1):
        n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        t = torch.linspace(0, 1, n + 1)
        xs = (x0 + (x1 - x0) * t).round().long()
        ys = (y0 + (y1 - y0) * t).round().long()
        for dx in range(-(width // 2), width - width // 2):
            for dy in range(-(width // 2), width - width // 2):
                self._dots(xs + dx, ys + dy, color)

    def polyline(self, xs, ys, color, width=1):
        for i in range(len(xs) - 1):
            self.line(xs[i], ys[i], xs[i + 1], ys[i + 1], color, width)

    def rect(self, x0, y0, x1, y1, color):
        self.px[max(y0, 0):min(y1, self.h), max(x0, 0):min(x1, self.w), :3] = torch.tensor(color)

    def _dots(self, xs, ys, color):
        ok = (xs >= 0) & (xs < self.w) & (ys >= 0) & (ys < self.h)
        self.px[ys[ok], xs[ok], :3] = torch.tensor(color)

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


def panel(canvas, box, series, colors):
    """Draw series (list of 1-D tensors) into box (x0, y0, x1, y1), scaled to fit."""
    x0, y0, x1, y1 = box
    canvas.rect(x0, y0, x1, y1, (0.96, 0.96, 0.96))
    lo = min(float(s.min()) for s in series)
    hi = max(float(s.max()) for s in series)
    span = hi - lo or 1.0
    for s, c in zip(series, colors, strict=False):
        n = s.shape[0]
        xs = [x0 + (x1 - x0) * i / max(n - 1, 1) for i in range(n)]
        ys = [y1 - (y1 - y0) * (float(v) - lo) / span for v in s]
        canvas.polyline(xs, ys, c)


def streams(clip, path, width=1200, height=900):
    """Six sensors' |a|, |w| and orientation angles against time (one row per sensor)."""
    imu = clip["imu"]
    t, n = imu.shape[:2]
    step = max(1, t // 600)
    imu = imu[::step]
    canvas = Canvas(width, height)
    rows = min(n, 6)
    rh = height // rows
    cw = width // 3
    for i in range(rows):
        acc = imu[:, i, 9:12].norm(dim=-1)
        gyro = imu[:, i, 12:15].norm(dim=-1)
        ang = rotations.matrix_to_euler_zyx(imu[:, i, :9].reshape(-1, 3, 3))
        y0 = i * rh + 6
        panel(canvas, (6, y0, cw - 6, y0 + rh - 12), [acc], [COLORS[i]])
        panel(canvas, (cw + 6, y0, 2 * cw - 6, y0 + rh - 12), [gyro], [COLORS[i]])
        panel(canvas, (2 * cw + 6, y0, 3 * cw - 6, y0 + rh - 12), list(ang.T), COLORS[:3])
    return canvas.save(path)

"""PNG charts: text lands where asked, and each chart reopens as a non-blank image with a dark title."""
import torch
from dualpose.addon.blender import font, plot
from dualpose.addon.core import charts
from dualpose.model import rotations


def _row(arch, layers, sensors, pred, paper=None):
    return {"model": f"{arch}{layers}-{sensors}", "arch": arch, "layers": layers, "sensors": sensors,
            "prediction_mm": pred, "reconstruction_mm": pred * 0.8, "std_mm": 20.0, "inference_ms": 1.5 * layers,
            "paper_error_mm": paper, "paper_std_mm": None, "paper_inference_ms": 2.0 if paper else None}


RESULT = {"rows": [_row("birnn", 2, 6, 95.0, 78.2), _row("seq", 1, 6, 88.0, 74.97), _row("dual", 1, 6, 82.0, 70.4),
                   _row("dual", 3, 6, 77.0, 65.37), _row("dual", 6, 6, 72.0), _row("birnn", 2, 8, 88.0),
                   _row("birnn", 2, 10, 81.0), _row("birnn", 2, 12, 74.0)]}


def _load(path):
    """Reopened PNG as [H, W, 4], top row first."""
    import bpy
    img = bpy.data.images.load(str(path))
    try:
        w, h = img.size
        px = torch.tensor(img.pixels[:]).reshape(h, w, 4).flip(0)
    finally:
        bpy.data.images.remove(img)
    return px


def _check(path, title_rows=50):
    px = _load(path)
    levels = (px[..., :3] * 255).round().long()
    distinct = torch.unique(levels[..., 0] * 65536 + levels[..., 1] * 256 + levels[..., 2]).numel()
    assert distinct >= 6, f"{path} looks blank ({distinct} colours)"
    dark = (px[:title_rows, :, :3].max(-1).values < 0.3).sum()
    assert dark > 100, f"{path} has no title ink"
    return px


def test_text_ink_where_expected():
    canvas = plot.Canvas(80, 60)
    w = font.draw_text(canvas, 10, 20, "8", scale=3)
    ys, xs = torch.nonzero(canvas.px[..., 0] < 0.5, as_tuple=True)
    assert (int(xs.min()), int(xs.max()) + 1, int(ys.min()), int(ys.max()) + 1) == (10, 10 + 15, 20, 20 + 21)
    assert w == font.text_width("8", 3) == 15
    assert font.text_width("ab", 2) == (5 + 1 + 5) * 2
    canvas = plot.Canvas(80, 60)
    font.draw_text(canvas, 70, 5, "-8", anchor="right")        # right-anchored: ink ends at x
    assert int(torch.nonzero(canvas.px[..., 0] < 0.5)[:, 1].max()) == 69
    canvas = plot.Canvas(60, 80)
    font.draw_text_vertical(canvas, 5, 40, "Ab", scale=2)     # reads upwards, centred on y
    ys, xs = torch.nonzero(canvas.px[..., 0] < 0.5, as_tuple=True)
    assert int(xs.min()) == 5 and int(xs.max()) < 5 + font.ROWS * 2
    assert abs((int(ys.min()) + int(ys.max()) + 1) / 2 - 40) <= 1
    for ch in "AZaz09 .,:;-+/()%=_<>|°*#'":
        assert ch in font.GLYPHS


def test_nice_ticks():
    assert plot.nice_ticks(0, 10) == [0, 2, 4, 6, 8, 10]
    assert plot.nice_limits(61.3, 97.0)[0] <= 61.3 and plot.nice_limits(61.3, 97.0)[-1] >= 97.0


def test_table_charts(scene, tmp_path):
    paths = charts.table_charts(RESULT, tmp_path / "table.png")
    assert [p.name for p in paths] == ["table.png", "table-scarcity.png"]
    for p in paths:
        _check(p)


def test_training_curve(scene, tmp_path):
    history = [{"epoch": i, "train": 0.01 / i, "val": 0.012 / i} for i in range(1, 6)]
    _check(charts.training_curve(history, tmp_path / "curve.png"))


def test_streams_labelled(scene, tmp_path):
    t = 240
    angle = torch.linspace(0, 3, t)
    rot = rotations.matrix_from_axis_angle(torch.stack([angle, 0 * angle, 0 * angle], -1))
    imu = torch.cat([rot.reshape(t, 1, 9).expand(t, 6, 9), torch.randn(t, 6, 6)], -1)
    clip = {"imu": imu, "sites": ["pelvis", "head", "left_wrist", "right_wrist", "left_ankle", "right_ankle"],
            "fps": 60}
    px = _check(plot.streams(clip, tmp_path / "streams.png"))
    assert (px[100:200, :120, :3].max(-1).values < 0.3).sum() > 50   # the site name beside the first row

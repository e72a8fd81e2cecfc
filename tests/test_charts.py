"""SVG charts: real text, and data marks whose count, values and geometry follow the data (no bpy)."""
import math
import xml.etree.ElementTree as ET

import pytest
import torch
from dualpose.addon.formats import charts
from dualpose.model.base import rotations

NS = "{http://www.w3.org/2000/svg}"


def _row(arch, layers, sensors, pred, paper=None):
    return {"model": f"{arch}{layers}-{sensors}", "arch": arch, "layers": layers, "sensors": sensors,
            "prediction_mm": pred, "reconstruction_mm": pred * 0.8, "std_mm": 20.0, "inference_ms": 1.5 * layers,
            "paper_error_mm": paper, "paper_std_mm": None, "paper_inference_ms": 2.0 if paper else None}


RESULT = {"rows": [_row("birnn", 2, 6, 95.0, 78.2), _row("seq", 1, 6, 88.0, 74.97), _row("dual", 1, 6, 82.0, 70.4),
                   _row("dual", 3, 6, 77.0, 65.37), _row("dual", 6, 6, 72.0), _row("birnn", 2, 8, 88.0),
                   _row("birnn", 2, 10, 81.0), _row("birnn", 2, 12, 74.0)]}


def _svg(path):
    root = ET.parse(path).getroot()
    assert root.tag == NS + "svg"
    return root


def _texts(root):
    return [t.text for t in root.iter(NS + "text")]


def _marks(root, cls, tag=None):
    return [e for e in root.iter(tag and NS + tag) if e.get("class") == cls]


def _points(line):
    return [tuple(map(float, p.split(","))) for p in line.get("points").split()]


def test_nice_ticks():
    assert charts.nice_ticks(0, 10) == [0, 2, 4, 6, 8, 10]
    assert charts.nice_limits(61.3, 97.0)[0] <= 61.3 and charts.nice_limits(61.3, 97.0)[-1] >= 97.0
    assert charts.fmt(-0.5) == "\u22120.5" and charts.fmt(150.0) == "150"


def test_svg_path_and_escaping(tmp_path):
    assert charts.svg_path(tmp_path / "a.png") == tmp_path / "a.svg"
    assert charts.svg_path(tmp_path / "a.SVG") == tmp_path / "a.SVG"
    svg = charts.Svg(100, 50)
    svg.text(10, 20, "a < b & c ± 1 \"q\"", class_="probe")
    root = _svg(svg.save(tmp_path / "probe.png"))
    assert (tmp_path / "probe.svg").exists() and not (tmp_path / "probe.png").exists()
    assert _marks(root, "probe", "text")[0].text == "a < b & c ± 1 \"q\""


def test_table_chart_bars_and_labels(tmp_path):
    paths = charts.table_charts(RESULT, tmp_path / "table.png")
    assert [p.name for p in paths] == ["table.svg", "table-scarcity.svg"]
    root = _svg(paths[0])
    texts = _texts(root)
    assert "Table 1: joint position error (mm)" in texts
    assert "measured prediction mm (± std)" in texts
    six = [r for r in RESULT["rows"] if r["sensors"] == 6]
    assert all(texts.count(r["model"]) == 2 for r in six)          # under both panels
    bars = _marks(root, "bar", "rect")
    by_series = {}
    for b in bars:
        by_series.setdefault(b.get("data-series"), []).append(b)
    # one bar per model and measure; dual6 has no paper figures, which shows as "n/a"
    want = {"prediction_mm": 5, "reconstruction_mm": 5, "paper_error_mm": 4, "inference_ms": 5,
            "paper_inference_ms": 4}
    assert {k: len(v) for k, v in by_series.items()} == want
    assert texts.count("n/a") == 2
    assert [float(b.get("data-value")) for b in by_series["prediction_mm"]] == [r["prediction_mm"] for r in six]
    assert [float(b.get("data-value")) for b in by_series["paper_error_mm"]] == [78.2, 74.97, 70.4, 65.37]
    assert "95.0" in texts and "65.4" in texts                       # value labels on the bars
    # heights are proportional to the values within a panel, and bars stand on one baseline
    error = by_series["prediction_mm"] + by_series["reconstruction_mm"] + by_series["paper_error_mm"]
    ratios = [float(b.get("height")) / float(b.get("data-value")) for b in error]
    assert max(ratios) - min(ratios) < 0.02 * max(ratios)
    assert len({round(float(b.get("y")) + float(b.get("height"))) for b in error}) == 1
    # the measured std as whiskers, one per measured prediction bar
    assert [float(e.get("data-value")) for e in _marks(root, "err")] == [20.0] * 5


def test_scarcity_chart(tmp_path):
    root = _svg(charts.scarcity_chart(RESULT, tmp_path / "s.svg"))
    (line,) = _marks(root, "series", "polyline")
    assert line.get("data-label") == "BiRNN"
    pts = _points(line)
    assert len(pts) == 4 and [p[0] for p in pts] == sorted(p[0] for p in pts)
    assert [p[1] for p in pts] == sorted(p[1] for p in pts)         # falling error: lower on the page each step
    refs = _marks(root, "ref", "line")
    assert [(r.get("data-label"), float(r.get("data-value"))) for r in refs] == [("DA-1", 82.0), ("DA-3", 77.0),
                                                                               ("DA-6", 72.0)]
    assert [float(r.get("y1")) for r in refs] == sorted(float(r.get("y1")) for r in refs)
    texts = _texts(root)
    assert "DA-3, 6 sensors: 77.0" in texts and "sensors" in texts and "prediction error mm" in texts


def test_streams_labelled(tmp_path):
    t = 240
    angle = torch.linspace(0, 3, t)
    rot = rotations.matrix_from_axis_angle(torch.stack([angle, 0 * angle, 0 * angle], -1))
    imu = torch.cat([rot.reshape(t, 1, 9).expand(t, 6, 9), torch.randn(t, 6, 6)], -1)
    sites = ["pelvis", "head", "left_wrist", "right_wrist", "left_ankle", "right_ankle"]
    path = charts.streams({"imu": imu, "sites": sites, "fps": 60}, tmp_path / "streams.png")
    assert path.name == "streams.svg"
    root = _svg(path)
    assert [e.text for e in _marks(root, "site", "text")] == [s.replace("_", " ") for s in sites]
    texts = _texts(root)
    assert "IMU streams: 6 sensors, 4.0 s at 60 Hz" in texts and "|a| m/s²" in texts and "|ω| rad/s" in texts
    series = _marks(root, "series", "polyline")
    assert len(series) == 6 * 5                                      # |a|, |w| and three angles per sensor
    roll = next(e for e in series if e.get("data-label") == "pelvis angle x")
    pts = _points(roll)
    assert len(pts) == t and pts[-1][1] < pts[0][1]                  # the roll rises 0 -> 3 rad: upwards


def test_root_plot_draws_both_paths_at_one_scale():
    from dualpose.addon.formats import rootplot
    paths = {"truth": [(0.0, 0.0), (3.0, 0.0), (3.0, 4.0)], "DualPose <heads>": [(0.0, 0.0), (0.0, 1.0)]}
    root = ET.fromstring(rootplot.svg(paths, "walk & turn"))
    assert root.tag == NS + "svg" and "walk & turn" in _texts(root) and "DualPose <heads>" in _texts(root)
    lines = {e.get("data-label"): _points(e) for e in _marks(root, "series", "polyline")}
    assert set(lines) == set(paths) and [len(p) for p in lines.values()] == [3, 2]
    (bar,) = _marks(root, "scale", "line")
    metre = float(bar.get("x2")) - float(bar.get("x1"))
    (a, b, c) = lines["truth"]
    # Equal axes, Y up the page: 3 m right is 3 bars, 4 m up is 4 bars upwards, 5 m across.
    assert b[0] - a[0] == pytest.approx(3 * metre, abs=0.2) and c[1] - b[1] == pytest.approx(-4 * metre, abs=0.2)
    assert math.dist(a, c) == pytest.approx(5 * metre, abs=0.3)


def test_learning_curve_fits_a_power_law(tmp_path):
    # points on y = 200·x^-0.5 exactly: the fit gives a and b back, and 50 mm at 16 minutes
    rows = [{"minutes": m, "reconstruction_mm": 200 * m ** -0.5, "prediction_mm": 300 * m ** -0.25} for m in (4, 9, 25)]
    path, fits, reach = charts.learning_curve(rows, tmp_path / "lc.svg", targets=(50.0,))
    assert fits["reconstruction_mm"] == pytest.approx((200.0, 0.5))
    assert fits["prediction_mm"] == pytest.approx((300.0, 0.25))
    assert reach["reconstruction_mm"][50.0] == pytest.approx(16.0)
    assert reach["prediction_mm"][50.0] == pytest.approx(6 ** 4)
    root = ET.fromstring(path.read_text())
    lines = {e.get("data-label"): _points(e) for e in _marks(root, "series", "polyline")}
    assert len(lines["reconstruction"]) == 3 and len(lines["prediction fit"]) == 41
    # the measured points fall, left to right, on the page (y grows downwards)
    (a, b, c) = lines["reconstruction"]
    assert a[0] < b[0] < c[0] and a[1] < b[1] < c[1]
    assert charts.minutes_for((100.0, 0.0), 50.0) == math.inf   # a flat curve never gets there

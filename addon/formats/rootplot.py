"""A top-down plot of root paths (issue 12) as SVG, drawn with charts.Svg: no numpy, no matplotlib.

``svg(paths)`` takes {label: [(x, y), ...]} in metres (world X right, Y up the page) and
returns the SVG text: one polyline per path, a start dot, a 1 m scale bar and a legend.
"""
from .charts import Svg

COLOURS = ("#222222", "#d62728", "#1f77b4", "#2ca02c")


def svg(paths, title="", width=640, height=420, margin=40):
    pts = [p for path in paths.values() for p in path]
    if not pts:
        raise ValueError("no points to plot")
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1.0)
    scale = min(width - 2 * margin, height - 2 * margin - 30) / span   # px per metre, equal axes
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2

    def px(x, y):
        return width / 2 + (x - cx) * scale, (height + 30) / 2 - (y - cy) * scale

    doc = Svg(width, height)
    if title:
        doc.text(margin, 22, title, 15)
    for k, (label, path) in enumerate(paths.items()):
        colour = COLOURS[k % len(COLOURS)]
        dash = "6 4" if k else None
        points = [px(x, y) for x, y in path]
        doc.polyline([a for a, _ in points], [b for _, b in points], colour, 2, stroke_dasharray=dash,
                     class_="series", data_label=label)
        doc.circle(*points[0], 4, colour)
        ly = 44 + 18 * k
        doc.line(width - 200, ly - 4, width - 176, ly - 4, colour, 2, stroke_dasharray=dash)
        doc.text(width - 170, ly, label)
    bx, by = margin, height - 14
    doc.line(bx, by, bx + scale, by, "#222", 2, class_="scale")
    doc.text(bx + scale + 6, by + 4, "1 m")
    return doc.tostring()

"""A top-down plot of root paths (issue 12) as SVG, written by hand: no numpy, no matplotlib.

``svg(paths)`` takes {label: [(x, y), ...]} in metres (world X right, Y up the page) and
returns the SVG text: one polyline per path, a start dot, a 1 m scale bar and a legend.
"""
from xml.sax.saxutils import escape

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

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="13">',
           f'<rect width="{width}" height="{height}" fill="white"/>']
    if title:
        out.append(f'<text x="{margin}" y="22" font-size="15">{escape(title)}</text>')
    for k, (label, path) in enumerate(paths.items()):
        colour = COLOURS[k % len(COLOURS)]
        coords = " ".join(f"{a:.1f},{b:.1f}" for a, b in (px(x, y) for x, y in path))
        dash = ' stroke-dasharray="6 4"' if k else ""
        out.append(f'<polyline points="{coords}" fill="none" stroke="{colour}" stroke-width="2"{dash}/>')
        sx, sy = px(*path[0])
        out.append(f'<circle cx="{sx:.1f}" cy="{sy:.1f}" r="4" fill="{colour}"/>')
        ly = 44 + 18 * k
        out.append(f'<line x1="{width - 200}" y1="{ly - 4}" x2="{width - 176}" y2="{ly - 4}" '
                   f'stroke="{colour}" stroke-width="2"{dash}/>')
        out.append(f'<text x="{width - 170}" y="{ly}">{escape(label)}</text>')
    bx, by = margin, height - 14
    out.append(f'<line x1="{bx}" y1="{by}" x2="{bx + scale:.1f}" y2="{by}" stroke="#222" stroke-width="2"/>')
    out.append(f'<text x="{bx + scale + 6:.1f}" y="{by + 4}">1 m</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"

"""Metres per unit of a mocap file, chosen from the size of its rest skeleton (no bpy).

A name alone cannot tell: the same CMU skeleton comes in cgspeed units, centimetres, and
metres when Blender's own BVH exporter wrote it. The size is orientation-free, so a rest pose
that is not upright (Bandai's bones lie along X) measures the same: the skeleton's span, the
longest path between two limb ends summed over the segment lengths, from the first joint
that branches (a dummy root's offset to the hips is a placement, not a segment).
"""
import math

from ...model.base.errors import DualPoseError

CMU = 0.0254 / 0.45   # ASF `length 0.45`: 1 unit = 1/0.45 inch = 0.056444 m
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": CMU}
SPAN = 2.2              # m: a typical adult's span (hand to hand, or hand to foot)
HUMAN = (1.0, 4.0)      # m: the spans any human rig falls in (a child to a tall adult with fingers)
HEIGHT_PER_SPAN = 0.75  # the height a span stands for (CMU, Daz, CC3 and Bandai rigs: 0.7-0.8)
HEIGHT_OK = (1.2, 2.2)  # m: an adult's height; outside it the unit (or the file) is likely wrong
NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres", "inch": "inches",
         "cmu": "CMU units (1/0.45 inch)", "x100": "100 times the file's unit setting",
         "x1000": "1000 times the file's unit setting"}
# Factors an FBX's numbers may be off by when its unit setting is wrong (Blender reads it in metres).
FBX_FACTORS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": CMU, "x100": 100.0, "x1000": 1000.0}


def span(parents, offsets):
    """The longest limb-end to limb-end path (file units). ``parents[i]`` is joint i's parent
    index (-1 for the root) and ``offsets[i]`` its offset from that parent."""
    kids = {i: [] for i in range(len(parents))}
    for i, p in enumerate(parents):
        if p >= 0:
            kids[p].append(i)
    top = next((i for i in range(len(parents)) if parents[i] < 0), 0)
    while len(kids[top]) == 1:
        top = kids[top][0]
    best = 0.0
    reach = {}   # joint -> the longest path down from it
    for i in reversed(_order(kids, top)):
        down = sorted((math.hypot(*offsets[c]) + reach[c] for c in kids[i]), reverse=True)
        reach[i] = down[0] if down else 0.0
        if len(down) >= 2:
            best = max(best, down[0] + down[1])
    return best


def _order(kids, top):
    order, stack = [], [top]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(kids[i])
    return order


def choose(file_span, name, cgspeed=False):
    """(unit name, metres per unit): cgspeed-named rigs are CMU units when that makes them
    human-sized; otherwise the unit whose span is nearest a typical adult's. A skeleton that no
    unit makes human-sized is refused, naming the height it found."""
    if cgspeed and HUMAN[0] <= file_span * CMU <= HUMAN[1]:
        return "cmu", CMU
    unit = min(UNITS, key=lambda u: abs(math.log(max(file_span, 1e-9) * UNITS[u] / SPAN)))
    metres = file_span * UNITS[unit]
    if not HUMAN[0] <= metres <= HUMAN[1]:
        height = file_span * HEIGHT_PER_SPAN
        raise DualPoseError(f"{name}: the skeleton is about {height:.2g} file units tall, which no unit (m, cm, mm, "
                            "inch, CMU) makes human-sized: DualPose needs a humanoid skeleton; check its "
                            "OFFSETs or export it again")
    return unit, UNITS[unit]


def height(file_span, metres):
    """The height (m) a skeleton of ``file_span`` file units stands for at ``metres`` per unit."""
    return file_span * metres * HEIGHT_PER_SPAN


def report(name, unit, file_span, metres):
    """(level, text): the unit chosen and the height it gives, one line; level "warning" when
    that height is outside HEIGHT_OK (a child's rig, or a unit misread), else "note"."""
    h = height(file_span, metres)
    text = f"{name}: units read as {NAMES.get(unit, unit)}, a figure about {h:.2f} m tall"
    if HEIGHT_OK[0] <= h <= HEIGHT_OK[1]:
        return "note", text
    return "warning", (text + f", outside {HEIGHT_OK[0]:g}-{HEIGHT_OK[1]:g} m: unless the rig is a child's, check "
                       "the skeleton's size and unit in the file")


def fbx_factor(span_m, name):
    """(label, factor) for an FBX whose skeleton Blender read ``span_m`` metres across: 1 where
    that is human-sized, else the factor (a wrong unit setting: cm or CMU units read as m, m read as
    cm) that makes the span nearest a typical adult's: IsaacGym's CMU FBX files read 43 m across,
    their numbers CMU units. Refused where no factor makes it human-sized."""
    if HUMAN[0] <= span_m <= HUMAN[1]:
        return "m", 1.0
    label = min(FBX_FACTORS, key=lambda u: abs(math.log(max(span_m, 1e-9) * FBX_FACTORS[u] / SPAN)))
    if not HUMAN[0] <= span_m * FBX_FACTORS[label] <= HUMAN[1]:
        raise DualPoseError(f"{name}: the skeleton is about {span_m * HEIGHT_PER_SPAN:.2g} m tall as Blender reads it, "
                            "which no unit makes human-sized: DualPose needs a humanoid skeleton; export it again")
    return label, FBX_FACTORS[label]

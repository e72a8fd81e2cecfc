"""Renders the guide's pictures: `.venv/bin/python docs/make_pictures.py` (needs ../shared/mocap).

sensors.png is a Workbench render; streams.svg and the Table 1 charts are SVG from addon/formats/charts.py.
`--charts` skips the render and redraws only the SVGs (Table 1 from the figures recorded in docs/benchmarks.md, which
take about 40 minutes of training to measure again: `dualpose table --png docs/img/table1.svg`).
"""

import pathlib
import re
import sys

import bpy
import dualpose
from mathutils import Vector

ROOT = pathlib.Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
MOCAP = ROOT.parent / "shared" / "mocap"


def render(path, target, distance=3.2, height=1.0, size=(960, 720)):
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.show_xray = False
    scene.render.resolution_x, scene.render.resolution_y = size
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location = Vector(target) + Vector((distance * 0.6, -distance, height))
    direction = Vector(target) - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def sensors_picture():
    """The default avatar with a 12-sensor layout; armatures and empties don't render, so each
    sensor gets a small box and three axis sticks."""
    from dualpose.addon.blender import avatar, sensors
    bpy.ops.wm.read_factory_settings(use_empty=True)
    person = avatar.build_avatar()
    for child in person.children:
        child.color = (0.75, 0.75, 0.78, 1)
    for s in sensors.place(person, 12):
        bpy.ops.mesh.primitive_cube_add(size=0.05)
        box = bpy.context.active_object
        box.color = (0.9, 0.2, 0.15, 1) if s.site in ("pelvis", "head", "left_wrist", "right_wrist", "left_ankle",
                                                       "right_ankle") else (0.95, 0.65, 0.1, 1)
        box.parent = s.empty
        box.matrix_parent_inverse.identity()
        box.location = (0, 0, 0)
        for axis, color in ((0, (1, 0, 0, 1)), (1, (0, 0.7, 0, 1)), (2, (0, 0.3, 1, 1))):
            bpy.ops.mesh.primitive_cylinder_add(radius=0.004, depth=0.08)
            stick = bpy.context.active_object
            stick.color = color
            stick.parent = s.empty
            stick.matrix_parent_inverse.identity()
            stick.location = [0.04 if k == axis else 0 for k in range(3)]
            stick.rotation_euler = [(0, 1.5708, 0), (1.5708, 0, 0), (0, 0, 0)][axis]
    bpy.context.scene.display.shading.color_type = "OBJECT"
    render(IMG / "sensors.png", (0, 0, 0.9), distance=3.4, height=0.5)


def streams_picture():
    from dualpose.addon.blender import sources
    from dualpose.addon.formats import charts
    charts.streams(sources.clip_from_bvh(MOCAP / "cmu_cgspeed_mb" / "02_01.bvh", 6), IMG / "streams.svg")


def table_pictures():
    """Table 1 and the scarcity chart from the table in docs/benchmarks.md (one row per model)."""
    from dualpose.addon.formats import charts
    from dualpose.model.training import table

    def num(cell):
        return None if cell in ("–", "-", "") else float(cell)

    rows = []
    for line in (ROOT / "docs" / "benchmarks.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        m = re.fullmatch(r"(birnn|seq|dual)(\d+)-(\d+)", cells[0])
        if not m:
            continue
        arch, layers, sensors = m[1], int(m[2]), int(m[3])
        pred, recon, std, _, _, ms, paper, paper_std, paper_ms = map(num, cells[2:11])
        rows.append({"model": cells[0], "arch": arch, "layers": layers, "sensors": sensors, "prediction_mm": pred,
                     "reconstruction_mm": recon, "std_mm": std, "inference_ms": ms, "paper_error_mm": paper,
                     "paper_std_mm": paper_std, "paper_inference_ms": paper_ms})
    want = len(table.TABLE_MODELS + table.SCARCITY_MODELS)
    assert len(rows) == want, f"found {len(rows)} of {want} Table 1 rows in docs/benchmarks.md"
    charts.table_charts({"rows": rows}, IMG / "table1.svg")


if __name__ == "__main__":
    dualpose.register()
    table_pictures()
    if "--charts" not in sys.argv:
        sensors_picture()
    streams_picture()
    print("pictures in", IMG, file=sys.stderr)
    import os
    os._exit(0)

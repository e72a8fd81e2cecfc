"""The README's main job, end to end, in a subprocess: ptys, live drive, record, bake, render."""
import json
import os
import pathlib
import subprocess
import sys

import pytest
from dualpose.addon.core import paths

DUALPOSE = pathlib.Path(sys.executable).parent / "dualpose"


pytestmark = pytest.mark.usefixtures("registered")


@pytest.mark.slow
@pytest.mark.skipif(not paths.bundled("dualpose.pt").is_file(), reason="no bundled checkpoint")
def test_demo_end_to_end(tmp_path, scene):
    proc = subprocess.run([str(DUALPOSE), "demo", "--out", str(tmp_path), "--json"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("frames", "reconstruction_mm", "prediction_mm", "latency_ms", "blend", "png"):
        assert key in summary, key
    # A wall-clock run: no sample is lost on the data path; a pose superseded before the main thread
    # took it is counted late by design, and on a heavily loaded 2-core machine that can be many.
    assert summary["frames"] > 100 and summary["calibrated"]
    assert summary["frames_dropped"] == summary["late"] <= 0.5 * summary["frames"], summary
    # The accuracy figures (eval on the take, offline, and the baked forecast): the README's 41.5 /
    # 36.7 / 33.0 mm with a margin of about half; an untrained network scores about 177 mm.
    for key in ("reconstruction_mm", "prediction_mm", "baked_prediction_mm"):
        assert 0 < summary[key] < 60, (key, summary[key])
    # The walk travels and so does the avatar (root motion recorded and keyed), against the truth.
    travel = summary["root_travel"]
    assert travel["true_m"] > 2.0 and travel["estimated_m"] > 0.5 * travel["true_m"], travel
    # The baked forecast walks on from the live take (root keys, as `bake` writes them).
    assert travel["forecast_m"] > 0.2 and travel["forecast_error_m"] < 0.5, travel

    import bpy
    bpy.ops.wm.open_mainfile(filepath=summary["blend"])
    avatar = bpy.data.objects["DualPose Avatar"]
    from dualpose.addon.blender import animdata
    curves = animdata.fcurves(avatar)
    assert curves and all(len(fc.keyframe_points) >= summary["frames"] for fc in curves[:5])
    assert len(avatar.dualpose.sensors) == 6

    img = bpy.data.images.load(summary["png"])
    px = list(img.pixels[:])
    values = {round(v, 2) for v in px[0::4][::97]}
    assert img.size[0] == 1280 and len(values) > 20   # not blank


def test_render_noise_filter_passes_everything_else(capfd):
    from dualpose.addon.blender import demo
    with demo._without_egl_noise():
        os.write(2, f"{demo.EGL_NOISE}: Arguments are inconsistent\n".encode())
        os.write(2, b"Error: a real problem\n")
    err = capfd.readouterr().err
    assert "a real problem" in err and demo.EGL_NOISE not in err

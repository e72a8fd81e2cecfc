"""The UI operators, run headless, and the training child process behind Train Model."""
import signal
import time

import bpy
import pytest
import torch
from dualpose.addon.blender import animdata
from dualpose.addon.blender import mocap as mocap_io
from dualpose.model.base import skeleton
from dualpose.model.network import checkpoint, networks
from dualpose.model.network.posemodel import PoseModel

pytestmark = pytest.mark.usefixtures("registered")


def test_place_remove_and_bone_map_operators(scene, mocap):
    obj, _ = mocap_io.import_bvh(mocap / "cmu_cgspeed_mb" / "02_01.bvh")
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.dualpose.place_imus(layout="8") == {"FINISHED"}
    assert [s.site for s in obj.dualpose.sensors] == list(skeleton.layout(8))
    assert bpy.ops.dualpose.edit_bone_map() == {"FINISHED"}
    entries = {e.joint: e.bone for e in obj.dualpose.bone_map}
    assert entries["left_knee"] == "LeftLeg" and len(entries) == 22
    assert bpy.ops.dualpose.remove_imus() == {"FINISHED"}
    assert not obj.dualpose.sensors


def test_place_on_a_mesh_fails_cleanly(scene):
    bpy.ops.mesh.primitive_cube_add()
    names = sorted(o.name for o in bpy.data.objects)
    with pytest.raises(RuntimeError, match="not an armature"):
        bpy.ops.dualpose.place_imus()
    assert sorted(o.name for o in bpy.data.objects) == names


def test_bake_and_show_prediction_operators(scene, mocap, tmp_path):
    torch.manual_seed(0)
    path = checkpoint.save(tmp_path / "m.pt", PoseModel(networks.model_config(arch="seq", layers=1),
                                                        skeleton.layout(6)))
    obj, fps = mocap_io.import_bvh(mocap / "cmu_cgspeed_mb" / "02_01.bvh")
    scene.render.fps = int(round(fps))
    bpy.context.view_layer.objects.active = obj
    bpy.ops.dualpose.place_imus(layout="6")
    scene.dualpose.model = str(path)
    scene.frame_set(200)
    assert bpy.ops.dualpose.show_prediction() == {"FINISHED"}
    curve = bpy.data.objects[f"{obj.name} prediction"]
    assert len(curve.data.splines) == 5 and len(curve.data.splines[0].points) == 31
    user_action = obj.animation_data.action

    def keys(action):
        return {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
                for fc in animdata.fcurves(obj, action)}
    before = keys(user_action)
    assert bpy.ops.dualpose.bake() == {"FINISHED"}
    baked = obj.animation_data.action
    assert baked != user_action and baked.name == f"{user_action.name} predicted"
    assert keys(user_action) == before   # the user's action untouched
    # The new action: the history up to frame 200, then the 30 predicted 60 Hz frames (every
    # second frame of this 120 fps scene) on every bone a joint maps to, none of them the recorded
    # future.
    from dualpose.addon.blender.binding import Binding
    step = round(scene.render.fps / 60)
    assert step == 2 and scene.dualpose.frames == 30
    predicted = [200 + step * (i + 1) for i in range(30)]
    after = keys(baked)
    assert after.keys() == before.keys()
    mapped = {b for b in Binding(obj).bones if b}
    keyed = set()
    for channel, points in after.items():
        history = [p for p in before[channel] if p[0] <= 200]
        assert points[:len(history)] == history, channel
        assert [p[0] for p in points[len(history):]] in ([], predicted), channel
        if len(points) > len(history):
            keyed.add(channel[0].split('"')[1])
    assert mapped <= keyed and len(mapped) >= 15, (mapped, keyed)
    recorded = dict(before[('pose.bones["LeftLeg"].rotation_euler', 0)])
    shown = dict(after[('pose.bones["LeftLeg"].rotation_euler', 0)])
    assert all(abs(shown[f] - recorded[f]) > 1e-6 for f in predicted)


@pytest.mark.slow
def test_training_child_process_finishes_and_cancels(tmp_path, mocap, scene):
    from dualpose.addon.blender import sensors, synth
    from dualpose.addon.core.train_job import TrainJob
    from dualpose.model.base import dataset
    for rel in ("cmu_cgspeed_mb/02_01.bvh", "cmu_daz_przestr/08_01.bvh", "cmu_daz_przestr/08_02.bvh"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj, fps = mocap_io.import_bvh(mocap / rel)
        sensors.place(obj, 6)
        dataset.save_clip(synth.synthesize(obj, fps=fps, source={"file": rel}), tmp_path / "clips")
    out = tmp_path / "ui.pt"
    job = TrainJob(["--data", str(tmp_path / "clips"), "--arch", "seq", "--layers", "1", "--out", str(out),
                    "--epochs", "1", "--epoch-windows", "128", "--batch", "16"])
    seen, done, deadline = [], False, time.monotonic() + 300
    while not done and time.monotonic() < deadline:
        last, done = job.poll()
        if last:
            seen.append(last)
        time.sleep(0.2)
    assert done and job.proc.returncode == 0, job.error()
    # The last line says done; per-step progress lines came before it.
    assert seen and seen[-1].get("done") and job.received > 1
    model, ckpt = checkpoint.load(out)   # the run asked for: one sequential layer, one epoch
    assert (model.config["arch"], model.config["layers"], len(ckpt["meta"]["history"])) == ("seq", 1, 1)
    # Cancel stops a run that is training (its first progress line is out), not one still starting.
    slow = TrainJob(["--data", str(tmp_path / "clips"), "--arch", "dual", "--layers", "6", "--out",
                     str(tmp_path / "never.pt"), "--epochs", "50"])
    deadline = time.monotonic() + 300
    while slow.received == 0 and slow.proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert slow.received > 0 and slow.proc.poll() is None, slow.error()
    slow.cancel()
    assert slow.proc.returncode in (-signal.SIGTERM, -signal.SIGKILL), slow.proc.returncode
    assert not (tmp_path / "never.pt").exists()

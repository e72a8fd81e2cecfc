"""Baking predicted frames: exact key counts, values equal to the model's output mapped
onto the rig (checked through Blender's own evaluation), and nothing else touched."""
import json
import subprocess
import sys

import bpy
import pytest
import torch
from dualpose.addon.blender import animdata, bake, sensors
from dualpose.addon.blender import mocap as mocap_io
from dualpose.addon.blender.binding import Binding
from dualpose.model.base import retarget, skeleton
from dualpose.model.base.errors import DualPoseError
from dualpose.model.base.rotations import matrix_from_sixd
from dualpose.model.network import checkpoint, networks
from dualpose.model.network.posemodel import PoseModel
from rig_families import FAMILIES, mixamo_names

pytestmark = pytest.mark.usefixtures("registered")


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    torch.manual_seed(0)
    model = PoseModel(networks.model_config(arch="dual", layers=1), skeleton.layout(6))
    for p in model.net.parameters():   # an untrained net that still moves: larger weights
        p.data.mul_(3.0)
    networks.forget_folds(model)
    return checkpoint.save(tmp_path_factory.mktemp("m") / "m.pt", model)


@pytest.fixture
def cmu(scene, mocap):
    obj, fps = mocap_io.import_bvh(mocap / "cmu_cgspeed_mb" / "02_01.bvh")
    scene.render.fps = int(round(fps))
    sensors.place(obj, 6)
    return obj


def _keys(obj, action):
    return {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
            for fc in animdata.fcurves(obj, action)}


@pytest.fixture(params=["cmu_cgspeed_mb/02_01.bvh", "accad_male2_bvh/Male2_B3_Walk.bvh"])
def at_120fps(request, scene, mocap):
    """A CMU rig and an ACCAD one (a zero pose that is no T-pose, mapped from its first frame)."""
    obj, fps = mocap_io.import_bvh(mocap / request.param)
    assert round(fps) == 120
    scene.render.fps = 120
    sensors.place(obj, 6)
    return obj


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_bake_keys_equal_the_model_through_blender(at_120fps, model_path):
    cmu = at_120fps
    model, _ = checkpoint.load(model_path)
    frame = 200
    user_action = cmu.animation_data.action
    before = _keys(cmu, user_action)
    summary = bake.bake(cmu, model, frame, 30, "new-action")
    assert summary["frames_baked"] == 30 and summary["first_frame"] == 202 and summary["last_frame"] == 260
    new = cmu.animation_data.action
    assert new != user_action and new.name == summary["action"]
    assert _keys(cmu, user_action) == before          # the user's action is untouched
    # Exactly 30 keys after F on every baked channel.
    baked = [fc for fc in animdata.fcurves(cmu, new) if fc.group and fc.group.name in
             {b for b in Binding(cmu).bones if b}]
    assert baked
    for fc in baked:
        assert sum(1 for k in fc.keyframe_points if k.co.x > frame) == 30, fc.data_path
    # Blender's evaluation of the baked frames gives back the network's output put through FK:
    # the 50 IMU frames up to F (scene frames at 120 fps, two per 60 Hz sample) straight into the
    # model, none of bake's own steps. The legs are left out: bake locks the planted feet there.
    clip, start = bake.history(cmu, user_action, frame, recipe=getattr(model, "synthesis", None))
    step = bpy.context.scene.render.fps / 60
    index = round((frame - start) / step) - clip["dropped_frames"] - 1   # the sample at scene frame F
    with torch.no_grad():
        out = model(clip["imu"][index - 49:index + 1].unsqueeze(0))[0, 1:]
    expected = retarget.to_global(matrix_from_sixd(out).double())
    b = Binding(cmu)
    legs = {skeleton.INDEX[f"{side}_{j}"] for side in ("left", "right") for j in ("hip", "knee", "ankle", "foot")}
    mapped = [j for j, name in enumerate(b.bones) if name and b.bones.count(name) == 1 and j not in legs]
    for i in (0, 14, 29):
        bpy.context.scene.frame_set(int(frame + step * (i + 1)))
        world = torch.stack([torch.tensor([list(r) for r in (cmu.matrix_world @ cmu.pose.bones[b.bones[j]].matrix)
                                           .to_3x3()], dtype=torch.float64) for j in range(22) if j in mapped])
        got = world @ b.rest_rot[mapped].transpose(-1, -2) @ b.retarget.C[mapped]
        assert torch.allclose(got, expected[i, mapped], atol=2e-3), (got - expected[i, mapped]).abs().max()


def test_insert_keeps_keys_outside_the_range(cmu, model_path):
    model, _ = checkpoint.load(model_path)
    action = cmu.animation_data.action
    before = _keys(cmu, action)
    bake.bake(cmu, model, 200, 10, "insert", "BEZIER")
    assert cmu.animation_data.action == action
    after = _keys(cmu, action)
    lo, hi = 201.99, 220.01
    for key, old in before.items():
        new = after[key]
        assert [k for k in old if not lo <= k[0] <= hi] == [k for k in new if not lo <= k[0] <= hi], key
    fc = next(fc for fc in animdata.fcurves(cmu, action) if fc.data_path.endswith('"LeftArm"].rotation_euler'))
    inside = [k for k in fc.keyframe_points if lo <= k.co.x <= hi]
    assert len(inside) == 10 and {k.interpolation for k in inside} == {"BEZIER"}


def test_replace_clears_later_keys(cmu, model_path):
    model, _ = checkpoint.load(model_path)
    bake.bake(cmu, model, 200, 30, "replace")
    fc = next(fc for fc in animdata.fcurves(cmu, cmu.animation_data.action)
              if fc.data_path.endswith('"LeftArm"].rotation_euler'))
    assert sum(1 for k in fc.keyframe_points if k.co.x > 200) == 30


def test_bad_input(cmu, model_path, scene):
    model, _ = checkpoint.load(model_path)
    with pytest.raises(DualPoseError, match="history"):
        bake.bake(cmu, model, 40)
    with pytest.raises(DualPoseError, match="frames must be"):
        bake.bake(cmu, model, 200, 31)
    bpy.ops.object.armature_add()
    with pytest.raises(ValueError, match="humanoid|armature"):
        bake.bake(bpy.context.active_object, model, 200)
    from dualpose.addon.blender import sources
    with pytest.raises(DualPoseError, match="checkpoint not found"):
        sources.load_model("/nonexistent/model.pt")


RIGIFY = r"""
import json, os, sys, bpy, torch
import dualpose
dualpose.register()
from dualpose.addon.blender import animdata, bake, sensors
from dualpose.model.network import checkpoint
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.preferences.addon_enable(module="rigify")
bpy.ops.object.armature_human_metarig_add()
bpy.ops.pose.rigify_generate()
rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.name != "metarig")
bpy.context.view_layer.objects.active = rig
sensors.place(rig, 6)
# Some motion: sway the torso control over 120 frames.
ctrl = rig.pose.bones["torso"]
for f in (1, 60, 120):
    ctrl.rotation_euler = (0.0, 0.0, 0.3 * (f % 2))
    ctrl.rotation_mode = "XYZ"
    ctrl.keyframe_insert("rotation_euler", frame=f)
bpy.context.scene.render.fps = 60
# The arms in FK, the legs left in IK (Rigify's default): each limb is baked in its own mode.
for side in (".L", ".R"):
    rig.pose.bones["upper_arm_parent" + side]["IK_FK"] = 1.0
mode_before = {n: rig.pose.bones[n]["IK_FK"] for n in ("upper_arm_parent.L", "thigh_parent.L", "thigh_parent.R")}
model, _ = checkpoint.load(sys.argv[1])
from dualpose.addon.blender.keying import Applier
from dualpose.model.base import retarget
applier = Applier(rig)
# The prediction the bake will key, computed first (afterwards the history's last IMU frame
# would see the baked frame after it).
clip, start = bake.history(rig, rig.animation_data.action, 100, applier.binding, getattr(model, "synthesis", None))
index, step = bake.imu_index(clip, 100, start)
basis = applier.basis(bake.predict_with_root(model, clip, index)[0][1:13])   # the keyed pose: feet locked
summary = bake.bake(rig, model, 100, 12, "new-action")
after = {fc.data_path + str(fc.array_index): sum(1 for k in fc.keyframe_points if k.co.x > 100)
         for fc in animdata.fcurves(rig, rig.animation_data.action)}
counts = {k: n for k, n in after.items() if n}
# The keys show: at baked frames the DEF limb bones point where the prediction puts them.
from dualpose.addon.blender import rigify
angles, ik_angles, foot_mm = [], [], []
for k in (0, 6, 11):
    bpy.context.scene.frame_set(101 + k)
    for name in ("DEF-upper_arm.L", "DEF-forearm.R", "DEF-thigh.L", "DEF-shin.R"):
        want = rigify._posed_matrix(rig, applier, basis[k], name).to_3x3().col[1]
        got = rig.pose.bones[name].matrix.to_3x3().col[1]
        (angles if "arm" in name else ik_angles).append(want.angle(got))
    for side in (".L", ".R"):   # the IK end control puts the foot where the predicted leg does, from the hip
        hip, foot = (rigify._posed_matrix(rig, applier, basis[k], n + side).translation
                     for n in ("DEF-thigh", "DEF-foot"))
        want = rig.pose.bones["DEF-thigh" + side].head + (foot - hip)
        foot_mm.append((rig.pose.bones["DEF-foot" + side].head - want).length * 1000)
bpy.context.scene.frame_set(50)   # a history frame: the limbs' modes are the user's, untouched
mode_after = {n: rig.pose.bones[n]["IK_FK"] for n in mode_before}
print("RESULT " + json.dumps({"summary": summary, "counts": counts, "max_angle": max(angles),
                              "max_ik_angle": max(ik_angles), "max_foot_mm": max(foot_mm),
                              "modes": [mode_before, mode_after]}), flush=True)
os._exit(0)   # rigify leaves a thread that hangs interpreter exit (bpy 4.5)
"""


@pytest.mark.slow
def test_bake_on_generated_rigify_rig(tmp_path):
    """The bundled model: real motion (an untrained net's mild poses once hid a wrong reference)."""
    from dualpose.addon.core import paths
    script = tmp_path / "rigify_bake.py"
    script.write_text(RIGIFY)
    proc = subprocess.run([sys.executable, str(script), str(paths.bundled("dualpose.pt"))], capture_output=True,
                          text=True, timeout=300)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(line[7:])
    assert result["summary"]["frames_baked"] == 12
    counts = result["counts"]   # keys after the frame: only on the controls, 12 each
    assert counts and set(counts.values()) == {12}, counts
    assert not [k for k in counts if k.startswith('pose.bones["DEF-')], counts
    assert any(k.startswith('pose.bones["upper_arm_fk.L"].rotation') for k in counts), counts   # FK arms
    assert not any(k.startswith('pose.bones["thigh_fk.L"]') for k in counts), counts
    assert 'pose.bones["foot_ik.L"].location0' in counts and any(   # IK legs: end control and chain base
        k.startswith('pose.bones["thigh_ik.R"].rotation') for k in counts), counts
    assert not any('["IK_FK"]' in k for k in counts), counts   # no limb is switched
    modes_before, modes_after = result["modes"]
    assert modes_before == modes_after and modes_before["thigh_parent.L"] == 0.0, result["modes"]
    assert result["max_angle"] < 0.05, result["max_angle"]   # radians: the DEF bones follow the keyed controls
    # IK legs: the foot exactly where the predicted leg puts it from the hip; the knee bends a few
    # degrees less than predicted (Rigify's IK chain, not the DEF bones, sets it).
    assert result["max_foot_mm"] < 5 and result["max_ik_angle"] < 0.15, result


def test_bake_range_reconstructs_every_frame(at_120fps, model_path):
    from dualpose.addon.blender import synth
    cmu = at_120fps
    model, _ = checkpoint.load(model_path)
    user_action = cmu.animation_data.action
    clip_frames = synth.synthesize(cmu, recipe=model.synthesis)["imu"].shape[0]   # 170 for 02_01
    summary = bake.reconstruct_range(cmu, model)
    assert summary["frames_baked"] == clip_frames - 49
    action = cmu.animation_data.action
    assert action != user_action
    fc = next(fc for fc in animdata.fcurves(cmu, action) if fc.data_path.endswith('"LeftArm"].rotation_euler'))
    keys = [k.co.x for k in fc.keyframe_points]
    # History before the first window is the user's, then one key per reconstructed frame (every 2nd at 120 fps).
    baked = [x for x in keys if summary["first_frame"] - 1e-3 <= x <= summary["last_frame"] + 1e-3]
    assert len(baked) == summary["frames_baked"] and baked[1] - baked[0] == 2


def _keys_after(obj, action, frame):
    return {(fc.data_path, fc.array_index): sum(1 for k in fc.keyframe_points if k.co.x > frame + 1e-4)
            for fc in animdata.fcurves(obj, action)}


@pytest.mark.parametrize("family", list(FAMILIES))
def test_bake_every_rig_family(family, scene, mocap, model_path):
    """Exactly the requested predicted keys after the frame, and no original key there
    (found on CC3/Bandai: a Float/Double crash; on CMU: 210 original keys kept after F)."""
    obj, fps = mocap_io.import_bvh(mocap / FAMILIES[family])
    scene.render.fps = int(round(fps))
    if family == "mixamo_named":
        mixamo_names(obj)
    sensors.place(obj, 6)
    model, _ = checkpoint.load(model_path)
    user = obj.animation_data.action
    before = _keys(obj, user)
    first = animdata.action_of(obj).frame_range[0]
    frame = int(first + fps / 60 * 64)
    summary = bake.bake(obj, model, frame, 12, "new-action")
    new = obj.animation_data.action
    assert new != user and _keys(obj, user) == before
    after = _keys_after(obj, new, frame)
    prefix = [f'pose.bones["{bpy.utils.escape_identifier(pb)}"].' for pb in bake.Applier(obj).order]
    keyed = {k: n for k, n in after.items() if any(k[0].startswith(p) for p in prefix)
             and (".rotation" in k[0] or k[0].startswith(prefix[0]))}
    assert keyed and set(keyed.values()) == {12}, family
    assert all(n == 0 for k, n in after.items() if k not in keyed), family   # none of the real future
    assert summary["channels"] == len([k for k in keyed])


def _evaluated_pelvis(obj, frames, bone="Hips"):
    """World head of the pelvis bone at scene frames, as Blender's depsgraph evaluates it."""
    scene = obj.users_scene[0]
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append(list(obj.matrix_world @ obj.pose.bones[bone].head))
    return torch.tensor(out, dtype=torch.float64)


def _steady_model(path, heads):
    """A network whose every output is fixed by hand: the rest pose in every frame, its inputs not
    turned to the pelvis heading; with heads: no foot ever planted (contact logits -20) and
    1 m/s along the heading frame's +y."""
    model = PoseModel(networks.model_config(arch="dual", layers=1, root="imu" if heads else False),
                      skeleton.layout(6), heading=False)
    with torch.no_grad():
        model.net.head.fc2.weight.zero_()   # its bias: identity rotations, no future offset
        if heads:
            model.net.root_head.fc2.weight.zero_()
            bias = model.net.root_head.fc2.bias.view(-1, 5)
            bias.zero_()
            bias[:, :2], bias[:, 3] = -20.0, 1.0
    networks.forget_folds(model)
    out = checkpoint.save(path, model)
    checkpoint.set_output(out, "off", smooth=0.5, anchor=0.0, knee_hinge=False)   # the aligned filter on
    return out


@pytest.mark.parametrize("heads", [True, False])
def test_bake_range_root_keys_follow_the_fused_path(cmu, heads, tmp_path):
    """bake --range keys the root bone's location so that Blender's own evaluation puts the
    pelvis where the network's outputs put it, worked out by hand: a model that says "rest pose,
    feet in the air, 1 m/s along +y" walks the rig's pelvis 1/60 m per 60 Hz frame along world +y
    (scaled from the canonical leg to the rig's); a pose-only one standing in the rest pose (the
    fallback: the lower foot planted, velocity zero) keeps it where the action's pelvis was."""
    from dualpose.addon.blender import synth
    from dualpose.model.training import data
    model, _ = checkpoint.load(_steady_model(tmp_path / "steady.pt", heads))
    assert model.has_root == heads
    clip = synth.synthesize(cmu, action=cmu.animation_data.action, recipe=model.synthesis)
    summary = bake.reconstruct_range(cmu, model)
    assert summary["root_motion"] == ("heads" if heads else "fallback") and summary["root_keys"] == "bone"
    bones, mw = cmu.data.bones, cmu.matrix_world
    rest_pelvis = mw @ bones["Hips"].head_local
    ankles = [(mw @ bones[b].head_local).z for b in ("LeftFoot", "RightFoot")]   # BVH bone = segment below
    # The canonical pelvis height above the ankles: the hip, thigh and shank offsets (model/skeleton).
    canonical = -sum(skeleton.OFFSETS[skeleton.INDEX[j]][2] for j in ("left_hip", "left_knee", "left_ankle"))
    scale = (rest_pelvis.z - sum(ankles) / 2) / canonical
    anchor = clip["root"][data.WINDOW - 1, :3, 3].double()   # metres; 02_01 imports in metres
    ks = torch.tensor([0, 10, 40, 80, 120], dtype=torch.float64)
    got = _evaluated_pelvis(cmu, [summary["first_frame"] + 2 * int(k) for k in ks])   # 120 fps: 2 per sample
    speed = 1.0 if heads else 0.0
    want = anchor + scale * torch.stack((0 * ks, speed * ks / 60, 0 * ks), -1)
    assert (got - want).norm(dim=-1).max() < 1e-3, (got - want)   # metres


def test_frame_100_of_02_01_is_not_past_the_end(cmu, model_path):
    """Found: cgspeed 02_01 at --frame 100 said "past the end of the action" on a 343-frame clip."""
    model, _ = checkpoint.load(model_path)
    assert bake.bake(cmu, model, 100, 5, "insert")["frames_baked"] == 5
    with pytest.raises(DualPoseError, match="history") as err:
        bake.bake(cmu, model, 90, 5, "insert")
    assert "past the end" not in str(err.value)


@pytest.mark.slow
def test_bench_bake_smoke(model_path):
    """`dualpose bench bake` in the suite: the CC3 rig, both writers, finite figures."""
    from dualpose.addon.bench.bake import bench_bake
    out = bench_bake(str(model_path), runs=3)
    assert out["bones_in_rig"] == 100 and out["channels"] > 0
    assert all(isinstance(v, (int, float)) and v == v and abs(v) != float("inf")
               for v in out.values() if not isinstance(v, str))
    assert out["speedup"] > 1


def test_new_action_keeps_the_original_in_the_saved_file(cmu, model_path, tmp_path):
    """Found: after a new-action bake the user's action had no user and was missing from the saved file."""
    from dualpose.addon.cli.common import saved_blend
    model, _ = checkpoint.load(model_path)
    user = cmu.animation_data.action.name
    before = _keys(cmu, cmu.animation_data.action)
    predicted = bake.bake(cmu, model, 200, 10, "new-action")["action"]
    out = saved_blend(tmp_path / "baked.blend")
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert {user, predicted} <= set(bpy.data.actions.keys())
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    assert _keys(obj, bpy.data.actions[user]) == before


@pytest.mark.parametrize("existing", ["LINEAR", "BEZIER"])
def test_write_keys_evaluates_like_blenders_own_update(scene, existing):
    """The bulk writer skips Blender's handle recompute only where no Bezier segment touches the
    written range: either way the curve evaluates as if every key had been set and fc.update() run."""
    bpy.ops.object.empty_add()
    obj = bpy.context.active_object
    action = bpy.data.actions.new("w")
    obj.animation_data_create().action = action
    curves = []
    for index in (0, 1):
        fc = animdata.ensure_fcurve(obj, action, "location", index)
        fc.keyframe_points.add(40)
        for k, p in enumerate(fc.keyframe_points):
            p.co = (k + 1, (k % 7) * 0.3)
            p.interpolation = existing
            p.handle_left_type = p.handle_right_type = "AUTO_CLAMPED"
        fc.update()
        curves.append(fc)
    frames, values = list(range(11, 21)), [0.1 * k * k for k in range(10)]
    animdata.write_keys(obj, action, "location", 0, frames, values)
    for p in curves[1].keyframe_points:   # the reference: the same keys through Blender's own update
        if 11 <= p.co.x <= 20:
            p.co.y = values[int(p.co.x) - 11]
            p.interpolation = "LINEAR"
    curves[1].update()
    for s in range(0, 410):
        f = 1 + s / 10
        assert curves[0].evaluate(f) == pytest.approx(curves[1].evaluate(f), abs=1e-5), f

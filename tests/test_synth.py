"""Placement and synthesis on real mocap, checked against Blender's own evaluation."""
import bpy
import pytest
import torch
from dualpose.addon.blender import mocap, rig, sampling, sensors, synth
from dualpose.addon.blender.binding import Binding
from dualpose.model.base import dataset, skeleton
from dualpose.model.base.errors import DualPoseError
from mathutils import Matrix

pytestmark = pytest.mark.usefixtures("registered")


def load(mocap_dir, rel):
    obj, fps = mocap.import_bvh(mocap_dir / rel)
    return obj, fps


@pytest.mark.parametrize("rel", ["cmu_cgspeed_mb/02_01.bvh", "cmu_iclone_cc3/002_01.bvh",
                                 "cmu_daz21_humanrobotgym/62_01.bvh"])
def test_torch_path_equals_blender_path(scene, mocap, rel):
    obj, fps = load(mocap, rel)
    sensors.place(obj, 6)
    fast = synth.synthesize(obj, fps=fps, method="fast")
    ref = synth.synthesize(obj, fps=fps, method="blender")
    assert fast["imu"].shape == ref["imu"].shape and fast["imu"].shape[1:] == (6, 15)
    # Positions and rotations agree to 1e-4 m / 1e-4 rad; the IMU differences amplify float32 rounding.
    assert (fast["joints"] - ref["joints"]).abs().max() < 1e-4
    assert (fast["rotations"] - ref["rotations"]).abs().max() < 1e-4
    assert (fast["root"] - ref["root"]).abs().max() < 1e-4
    assert (fast["imu"][..., :9] - ref["imu"][..., :9]).abs().max() < 1e-4
    assert (fast["imu"][..., 9:] - ref["imu"][..., 9:]).abs().max() < 0.05


def test_sensor_pose_equals_the_empty(scene, mocap):
    obj, _ = load(mocap, "cmu_cgspeed_mb/02_01.bvh")
    sensors.place(obj, 6)
    names = [s.bone for s in obj.dualpose.sensors]
    world = sampling.sample_blender(obj, names, [40])[0]
    scene.frame_set(40)
    for i, s in enumerate(obj.dualpose.sensors):
        computed = world[i] @ rig.to_tensor(sensors.offset_matrix(s))
        assert torch.allclose(computed, rig.to_tensor(s.empty.matrix_world), atol=1e-5), s.site


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_placement_sits_on_the_surface_with_canonical_orientation(scene, mocap):
    obj, _ = load(mocap, "cmu_iclone_cc3/001_08.bvh")
    placed = sensors.place(obj, 6)
    assert [s.site for s in placed] == list(skeleton.layout(6))
    assert all(s.empty.name.startswith("IMU.") and s.empty.parent_bone == s.bone for s in placed)
    b = Binding(obj)
    scene.frame_set(1)
    for s in placed:
        bone = obj.pose.bones[s.bone]
        head = obj.matrix_world @ bone.head
        tail = obj.matrix_world @ bone.tail
        p = s.empty.matrix_world.translation
        axis = (tail - head).normalized()
        off_axis = ((p - head) - axis * (p - head).dot(axis)).length
        assert off_axis > 0.02, s.site   # outside the bone, on the skin
    assert b.retarget.B.shape == (3, 3)


def test_layouts_and_moving_an_empty_updates_its_offset(scene, mocap):
    obj, _ = load(mocap, "cmu_cgspeed_mb/02_01.bvh")
    for n in (8, 10, 12):
        assert [s.site for s in sensors.place(obj, n)] == list(skeleton.layout(n))
    sensors.place(obj, 6)
    s = obj.dualpose.sensors[0]
    before = Matrix(s.offset)
    s.empty.location.x += 0.05
    sensors.sync_offsets(obj)
    after = Matrix(s.offset)
    assert abs((after.translation - before.translation).length - 0.05) < 1e-5


def test_sensors_survive_save_and_reload(scene, mocap, tmp_path):
    obj, _ = load(mocap, "cmu_cgspeed_mb/02_01.bvh")
    sensors.place(obj, 6)
    obj.dualpose.sensors[1].port = "/dev/ttyUSB1"
    offsets = [Matrix(s.offset).copy() for s in obj.dualpose.sensors]
    path = tmp_path / "s.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    assert [s.site for s in obj.dualpose.sensors] == list(skeleton.layout(6))
    assert obj.dualpose.sensors[1].port == "/dev/ttyUSB1"
    assert all(Matrix(s.offset) == m for s, m in zip(obj.dualpose.sensors, offsets, strict=True))
    assert all(s.empty is not None for s in obj.dualpose.sensors)


def test_remove_deletes_empties(scene, mocap):
    obj, _ = load(mocap, "cmu_cgspeed_mb/02_01.bvh")
    sensors.place(obj, 6)
    sensors.remove(obj)
    assert len(obj.dualpose.sensors) == 0
    assert not [o for o in bpy.data.objects if o.name.startswith("IMU.")]


def test_reference_first_frame_dropped_and_units_in_metres(scene, mocap):
    obj, fps = load(mocap, "cmu_cgspeed_mb/01_01.bvh")
    sensors.place(obj, 6)
    clip = synth.synthesize(obj, fps=fps)
    assert clip["dropped_frames"] == 1
    assert 0.7 < float(clip["joints"][:, 0, 2].median()) < 1.2   # pelvis height in metres
    # Without the T-pose frame there is no huge acceleration spike at the start.
    assert float(clip["imu"][:3, :, 9:12].norm(dim=-1).max()) < 60


def test_held_reference_pose_before_a_jump_dropped(scene, mocap):
    # CMU 09_10 (Daz-friendly) holds its reference pose for frames 0-4, then jumps 2 m.
    obj, fps = load(mocap, "cmu_daz_przestr/09_10.bvh")
    sensors.place(obj, 6)
    clip = synth.synthesize(obj, fps=fps)
    assert 5 <= clip["dropped_frames"] <= 7
    assert float(clip["root_velocity"][:10].norm(dim=-1).max()) < 8   # a run's start, not a 100 m/s jump
    assert float(clip["imu"][:10, :, 9:12].norm(dim=-1).max()) < 200


def test_dataset_round_trips_weights_only(scene, mocap, tmp_path):
    obj, fps = load(mocap, "cmu_cgspeed_mb/02_01.bvh")
    sensors.place(obj, 6)
    clip = synth.synthesize(obj, fps=fps, source={"file": "x/02_01.bvh", "licence": "CMU"})
    path = dataset.save_clip(clip, tmp_path)
    back = torch.load(path, weights_only=True)
    assert set(back) == set(dataset.KEYS)
    assert torch.equal(back["imu"], clip["imu"]) and back["imu"].dtype == torch.float32
    assert back["sites"] == list(skeleton.layout(6)) and back["fps"] == 60
    assert back["joints"].shape == (clip["imu"].shape[0], 22, 3)
    assert back["rotations"].shape == (clip["imu"].shape[0], 22, 3, 3)


def _snapshot():
    return sorted((o.name, tuple(map(tuple, o.matrix_world))) for o in bpy.data.objects), len(bpy.data.actions)


def test_non_armature_and_non_humanoid_rejected_untouched(scene):
    bpy.ops.mesh.primitive_cube_add()
    before = _snapshot()
    with pytest.raises(DualPoseError, match="not an armature"):
        sensors.place(bpy.context.active_object)
    bpy.ops.object.armature_add()
    arm = bpy.context.active_object
    before = _snapshot()
    with pytest.raises(ValueError, match="not a humanoid"):
        sensors.place(arm)
    assert _snapshot() == before


def test_bad_animation_inputs(scene, mocap):
    obj, fps = load(mocap, "cmu_cgspeed_mb/02_01.bvh")
    sensors.place(obj, 6)
    action = obj.animation_data.action
    obj.animation_data.action = None
    with pytest.raises(DualPoseError, match="no animation"):
        synth.synthesize(obj)
    short = bpy.data.actions.new("short")
    obj.animation_data.action = short
    fc = short.fcurve_ensure_for_datablock(obj, 'pose.bones["Hips"].location', index=0)
    fc.keyframe_points.add(2)
    fc.keyframe_points.foreach_set("co", [1, 0.0, 2, 0.1])
    with pytest.raises(DualPoseError, match="at least 3"):
        synth.synthesize(obj)
    obj.animation_data.action = action
    from dualpose.addon.blender import animdata
    curve = animdata.fcurves(obj, action)[4]
    curve.keyframe_points[10].co.y = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        synth.synthesize(obj, method="fast")
    curve.keyframe_points[10].co.y = 0.0
    obj.scale = (1, -1, 1)
    with pytest.raises(DualPoseError, match="negative scale"):
        synth.synthesize(obj)


def test_missing_sites_listed(scene, mocap):
    obj, _ = load(mocap, "cmu_cgspeed_mb/02_01.bvh")
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for side in ("Left", "Right"):   # cut both arms off
        for name in (f"{side}Shoulder", f"{side}Arm", f"{side}ForeArm", f"{side}Hand"):
            obj.data.edit_bones.remove(obj.data.edit_bones[name])
    bpy.ops.object.mode_set(mode="OBJECT")
    with pytest.raises(ValueError) as err:
        sensors.place(obj, 6)
    assert "wrist" in str(err.value) or "elbow" in str(err.value) or "humanoid" in str(err.value)
    assert "by hand" in str(err.value)
    assert len(obj.dualpose.sensors) == 0


@pytest.mark.parametrize("rel", ["cmu_cgspeed_mb/02_01.bvh", "cmu_iclone_cc3/002_01.bvh",
                                 "cmu_daz21_humanrobotgym/62_01.bvh", "bandai_namco_nc/dataset-1_bow_active_001.bvh"])
def test_canonical_segments_follow_the_rig(scene, mocap, rel):
    """Canonical FK of the ground-truth rotations points every limb segment where the rig's does,
    whatever the rig's rest pose (Bandai's rest has every bone along X)."""
    from dualpose.model.base import fk
    obj, fps = load(mocap, rel)
    sensors.place(obj, 6)
    clip = synth.synthesize(obj, fps=fps)
    pos = fk.canonical_fk(clip["rotations"].double())[0]
    rig_pos = clip["joints"].double()
    for a, b in (("left_hip", "left_knee"), ("left_knee", "left_ankle"), ("right_shoulder", "right_elbow"),
                 ("left_elbow", "left_wrist"), ("spine1", "neck")):
        i, j = skeleton.INDEX[a], skeleton.INDEX[b]
        cos = torch.nn.functional.cosine_similarity(pos[:, j] - pos[:, i], rig_pos[:, j] - rig_pos[:, i], dim=-1)
        assert float(cos.median()) > 0.97, (a, b, float(cos.median()))


def test_bench_fidelity_smoke(scene, mocap):
    from dualpose.addon.bench import fidelity
    out = fidelity.bench_fidelity([mocap / "cmu_cgspeed_mb" / "02_01.bvh"], mocap / "xio_imu_mocap_real_imu",
                                  acc_lowpass=6.0)
    rows = {(r["source"], r["site"]): r for r in out["rows"]}
    real = rows[("x-io real log", "pelvis")]
    assert 0.5 < real["acc_median"] < 3.0 and 40 < real["fps"] < 60   # a body-worn sensor, about 50 Hz
    phys, paper = rows[("02_01 (physical)", "pelvis")], rows[("02_01 (paper)", "pelvis")]
    # The physical recipe removes the differentiated marker noise: lower |a|, little energy above 10 Hz.
    assert phys["acc_median"] < 0.5 * paper["acc_median"] and phys["acc_above_10hz"] < paper["acc_above_10hz"]
    assert phys["gyro_median"] == paper["gyro_median"]                  # only accelerations change
    assert {r["site"] for r in out["rows"]} == {"pelvis", "lower_leg", "foot"}
    # the network's input filter, the same on both: it takes the real log's energy above 10 Hz away
    seen = rows[("x-io real log, low-pass 6 Hz", "pelvis")]
    assert seen["acc_above_10hz"] < 0.5 * real["acc_above_10hz"] and seen["gyro_median"] == real["gyro_median"]
    assert rows[("02_01 (physical, low-pass 6 Hz)", "pelvis")]["acc_above_10hz"] <= phys["acc_above_10hz"]
    assert all(abs(sum(r["acc_bands"]) - 1.0) < 0.01 for r in out["rows"])


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_bundled_model_matches_the_current_synthesis(scene, mocap):
    """A synthesis change (equations, stencil, a rig family's binding) must retrain the bundled model."""
    from dualpose.addon.blender import sources
    from dualpose.model.network import checkpoint
    from dualpose.model.synthesis import imu
    ckpt = checkpoint.read(sources.bundled_path())
    meta = ckpt["meta"]
    assert meta.get("synthesis") == imu.RECIPE, "the bundled model was trained on another IMU recipe: retrain it"
    reference = meta.get("synthesis_reference")
    assert reference, "the bundled checkpoint has no synthesis reference: retrain it with `dualpose train`"
    now = synth.synthesis_reference(meta["synthesis"], mocap, clips=tuple(reference))
    for clip, stats in reference.items():
        for key in ("mean", "std"):
            assert torch.allclose(torch.tensor(now[clip][key]), torch.tensor(stats[key]), atol=2e-3), \
                f"{clip}: synthesis changed since the bundled model was trained ({key}): retrain it"


def test_bench_synth_smoke(scene, mocap, monkeypatch):
    """`bench synth` on a clip, its clock explicit: each sampling path runs for real and then takes
    a scripted time on the bench's clock, so its rates are checked against those times."""
    import types

    from dualpose.addon.bench import synth as bench
    from dualpose.addon.blender import sampling
    clock = [0.0]
    fast_s = [9.0, 0.4, 0.2, 0.9, 0.3, 0.1]   # the warm-up (not timed), then five runs: median 0.3, mean 0.38
    calls = []

    def taking(fn, seconds):
        def run(*args, **kwargs):
            out = fn(*args, **kwargs)
            clock[0] += seconds[len(calls)] if fn is sample_fast else seconds
            calls.append(fn.__name__)
            return out
        return run
    sample_fast = sampling.sample_fast
    monkeypatch.setattr(bench, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    monkeypatch.setattr(sampling, "sample_fast", taking(sample_fast, fast_s))
    monkeypatch.setattr(sampling, "sample_blender", taking(sampling.sample_blender, 2.0))
    path = mocap / "cmu_cgspeed_mb" / "02_01.bvh"
    r = bench.bench_synth(path)
    assert calls == ["sample_fast"] * 6 + ["sample_blender"]
    # Against the file itself: its joints and its "Frames:" line.
    text = path.read_text().splitlines()
    frames = next(int(ln.split()[1]) for ln in text if ln.startswith("Frames:"))
    assert r["bones"] == sum(ln.split()[0] in ("ROOT", "JOINT") for ln in text if ln.strip()) and r["frames"] == frames
    # The torch path's rate is over the median of its five timed runs (0.3 s), Blender's over its
    # one run (2 s); the two sampling paths agree.
    assert r["torch_frames_per_s"] == round(frames / 0.3, 1) and r["blender_frames_per_s"] == round(frames / 2.0, 1)
    assert r["ratio"] == round(2.0 / 0.3, 1)
    assert r["max_position_diff_m"] < 1e-4

"""Mocap formats at their edges (issue 33, items 5, 6, 9, 12, 15, 17, 18): another actor's
skeleton, clips too short at 60 Hz, motion in place, truncated files, the unit said, FBX in.
Each case runs the real CLI (or importer) on real files in headless Blender."""
import json
import pathlib

import bpy
import pytest
import torch
from cli_helpers import cli, failed
from dualpose.addon.blender import mocap as mocap_io
from dualpose.addon.blender import sensors, sources, synth
from dualpose.addon.formats import asfamc, units
from dualpose.model.base import dataset
from dualpose.model.base.errors import DualPoseError
from dualpose.model.synthesis import synthesis

pytestmark = pytest.mark.usefixtures("registered")

CMU = "cmu_cgspeed_mb/02_01.bvh"          # 120 fps, CMU units, frame 0 a T-pose
CC3 = "cmu_iclone_cc3/001_08.bvh"         # 60 fps, cm
DAZ = "cmu_daz_przestr/08_01.bvh"         # 120 fps, cm
HDM = "hdm05_asfamc"
HDM_BD = "HDM_bd_rotateArmsBothBackward1Reps_003_120.amc"   # 85 frames, standing


def _crop(src, dst, start=0, count=None, in_place=False, scale=1.0):
    """``src`` with frames [start, start + count), its OFFSETs and positions times ``scale``;
    ``in_place``: the root's position channels removed (the motion in place)."""
    text = pathlib.Path(src).read_text()
    hierarchy, motion = text.split("MOTION", 1)
    columns = mocap_io._channels(hierarchy)
    root = columns[0][0]
    keep = [k for k, (joint, ch) in enumerate(columns) if not (in_place and joint == root and "position" in ch)]
    out, seen_root = [], False
    for line in hierarchy.split("\n"):
        words = line.split()
        if words and words[0] == "OFFSET" and scale != 1.0:
            line = line[:line.index("OFFSET")] + "OFFSET " + " ".join(repr(float(v) * scale) for v in words[1:])
        if words and words[0] == "CHANNELS" and in_place and not seen_root:
            seen_root = True
            rot = [w for w in words[2:] if "rotation" in w]
            line = line[:line.index("CHANNELS")] + f"CHANNELS {len(rot)} " + " ".join(rot)
        out.append(line)
    rows = [ln for ln in motion.split("\n")[1:] if ln.strip() and not ln.lstrip().startswith("Frame")]
    rows = rows[start:start + count if count else None]
    frame_time = [ln for ln in motion.split("\n") if ln.startswith("Frame Time")][0]
    table = []
    for row in rows:
        values = row.split()
        table.append(" ".join(repr(float(values[k]) * scale) if "position" in columns[k][1] else values[k]
                              for k in keep))
    pathlib.Path(dst).write_text("\n".join(out) + f"MOTION\nFrames: {len(table)}\n{frame_time}\n"
                                 + "\n".join(table) + "\n")
    return pathlib.Path(dst)


def _lines(err, level):
    return [ln for ln in err.splitlines() if f": {level}: " in ln]


def _clip(folder):
    [path] = pathlib.Path(folder).glob("*.pt")
    return torch.load(path, weights_only=True)


# --- item 18: FBX in, through Blender's own importer ------------------------------------------------

def _export_fbx(bvh, path, **options):
    """The BVH's armature, skinned (a vertex at each bone, so the file holds its bind pose, as a
    character's FBX does), written by Blender's FBX exporter with its animation baked."""
    obj, _ = sources.armature_from_bvh(bvh)
    scene = obj.users_scene[0]
    start, end = obj.animation_data.action.frame_range
    scene.frame_start, scene.frame_end = int(start), int(end)
    mesh = bpy.data.meshes.new("skin")
    mesh.from_pydata([obj.matrix_world @ b.head_local for b in obj.data.bones], [], [])
    skin = bpy.data.objects.new("skin", mesh)
    scene.collection.objects.link(skin)
    for i, bone in enumerate(obj.data.bones):
        skin.vertex_groups.new(name=bone.name).add([i], 1.0, "REPLACE")
    skin.parent = obj
    skin.modifiers.new("armature", "ARMATURE").object = obj
    for o in bpy.data.objects:
        o.select_set(o in (obj, skin))
    bpy.context.view_layer.objects.active = obj
    bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={"ARMATURE", "MESH"},
                             bake_anim=True, bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
                             bake_anim_simplify_factor=0.0, add_leaf_bones=False, **options)
    return pathlib.Path(path)


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_synth_fbx_gives_the_bvhs_clip(capsys, mocap, tmp_path):
    """An FBX Blender's exporter wrote from a real BVH, with other bone axes (the bones' rolls
    change) and a wrong unit setting (Blender reads it 100 times too small), synthesizes the clip
    the BVH does: the axes do not count, the unit is found from the skeleton's size."""
    bvh = _crop(mocap / CMU, tmp_path / "walk.bvh", count=200)
    fbx = _export_fbx(bvh, tmp_path / "walk.fbx", primary_bone_axis="X", secondary_bone_axis="-Z",
                      global_scale=0.01, apply_scale_options="FBX_SCALE_UNITS")
    rc, _, err = cli(capsys, "synth", "--bvh", bvh, "--out", tmp_path / "from_bvh")
    assert rc == 0, err[-1500:]
    rc, _, err = cli(capsys, "synth", "--fbx", fbx, "--out", tmp_path / "from_fbx")
    assert rc == 0, err[-1500:]
    assert [ln.split(": note: ")[1] for ln in _lines(err, "note")] == [
        "walk.fbx: units read as 100 times the file's unit setting, a figure about 1.86 m tall"], err
    ref, clip = _clip(tmp_path / "from_bvh"), _clip(tmp_path / "from_fbx")
    assert clip["source"]["licence"] == "CMU" and clip["source"]["unit"] == "fbx x100"
    assert clip["imu"].shape == ref["imu"].shape and clip["source"]["fps"] == pytest.approx(120.0)
    # measured: joints 2e-6 m, rotations 7e-6, IMU 2.4e-4 (m/s² of accelerations up to 30)
    assert (clip["joints"] - ref["joints"]).abs().max() < 1e-4
    assert (clip["rotations"] - ref["rotations"]).abs().max() < 1e-4
    assert (clip["imu"] - ref["imu"]).abs().max() < 2e-3


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_a_real_cmu_fbx_gives_its_bvhs_clip(scene, mocap):
    """IsaacGym's CMU 49_08 FBX (its numbers CMU units, read 43 m across) and the BVH made from it."""
    folder = mocap / "cmu_fbx2bvh_isaacgym"
    ref = sources.clip_from_bvh(folder / "49_08.bvh")
    obj, fps = sources.armature_from_fbx(folder / "49_08_cmu.fbx", 6)
    assert fps == 120 and obj["dualpose_unit"] == "fbx cmu"
    assert [a.name for a in bpy.data.actions] == ["49_08|49_08|49_08"]   # imported again: the first one gone
    clip = synth.synthesize(obj, fps=fps)
    assert clip["imu"].shape == ref["imu"].shape
    assert (clip["joints"] - ref["joints"]).abs().max() < 1e-4   # measured 2e-6 m
    assert (clip["imu"] - ref["imu"]).abs().max() < 2e-3          # measured 2.2e-4


def test_a_scaled_armature_gives_the_same_clip(scene, mocap, cmu_clip):
    """An armature object scaled 0.01 with bones 100 times longer (an FBX rig in centimetres, as
    Mixamo's import) is the same body: its rotations had the scale in them and failed the mapping."""
    ref = cmu_clip   # 02_01 as it is
    sources.empty_scene(120)
    obj, fps = mocap_io.import_bvh(mocap / CMU, unit=("cmu", units.CMU * 100))
    obj.scale = (0.01, 0.01, 0.01)
    bpy.context.view_layer.update()
    sensors.place(obj, 6)
    clip = synth.synthesize(obj, fps=fps)
    assert (clip["joints"] - ref["joints"]).abs().max() < 1e-4
    assert (clip["imu"] - ref["imu"]).abs().max() < 1e-3


def test_fbx_is_accepted_where_a_bvh_is_and_bad_fbx_get_one_line(capsys, mocap, tmp_path):
    import argparse

    from dualpose.addon.cli import build_parser
    for argv in (["eval", "--fbx", "a.fbx"], ["bake", "--fbx", "a.fbx", "--frame", "1", "--out", "o.blend"],
                 ["synth", "--fbx", "a.fbx", "b.fbx", "--out", "o"]):
        args = build_parser().parse_args(argv)
        assert isinstance(args, argparse.Namespace) and "a.fbx" in str(args.bvh)
    text = tmp_path / "text.fbx"
    text.write_text("; FBX 7.4.0 project file\nFBXHeaderExtension:  {\n")
    failed(capsys, 1, ["text.fbx is an ASCII FBX", "binary FBX"], "synth", "--fbx", text, "--out", tmp_path / "o")
    bvh = tmp_path / "walk.fbx"
    bvh.write_bytes((mocap / CMU).read_bytes())
    failed(capsys, 1, ["walk.fbx is not an FBX file"], "synth", "--fbx", bvh, "--out", tmp_path / "o")
    assert not (tmp_path / "o").exists()


# --- item 5: an AMC with another actor's skeleton ---------------------------------------------------

def test_an_amc_with_another_actors_asf_is_a_warning(capsys, mocap, tmp_path):
    """Found: `synth --amc HDM_bd_... --asf HDM_mm.asf` synthesized bd's motion on mm's bones, no word."""
    amc = mocap / HDM / HDM_BD
    rc, _, err = cli(capsys, "synth", "--amc", amc, "--asf", mocap / HDM / "HDM_mm.asf", "--out", tmp_path / "a")
    assert rc == 0, err[-1500:]
    [line] = _lines(err, "warning")
    assert line.startswith("dualpose synth: warning: " + HDM_BD + " is actor HDM_bd's motion, but HDM_mm.asf")
    assert "pass --asf HDM_bd.asf" in line
    sk = asfamc.Skeleton(mocap / HDM / "HDM_bd.asf")   # its own skeleton: no word
    assert asfamc.mismatch(amc, sk, asfamc.read_motion(amc, sk)[0]) is None


def test_feet_through_the_floor_say_the_skeleton_is_not_the_motions(capsys, mocap, tmp_path):
    """Names that say nothing (a folder's only .asf): bd's root heights on bk's longer legs put
    the feet through the floor."""
    (tmp_path / "jump.amc").write_bytes((mocap / HDM / HDM_BD).read_bytes())
    (tmp_path / "skeleton.asf").write_bytes((mocap / HDM / "HDM_bk.asf").read_bytes())
    rc, _, err = cli(capsys, "synth", "--amc", tmp_path / "jump.amc", "--out", tmp_path / "o")
    assert rc == 0, err[-1500:]
    [line] = _lines(err, "warning")
    assert "jump.amc with skeleton.asf: its feet go" in line and "through the floor" in line, line
    for actor in ("bd", "bk", "dg", "mm", "tr"):   # a clip of each actor with its own skeleton: no word
        sk = asfamc.Skeleton(mocap / HDM / f"HDM_{actor}.asf")
        amc = min((mocap / HDM).glob(f"HDM_{actor}_*"), key=lambda p: p.stat().st_size)
        motion, _ = asfamc.read_motion(amc, sk)
        assert asfamc.mismatch(tmp_path / amc.name, sk, motion) is None, amc.name   # not named for it


# --- items 6 and 15: a clip too short at 60 Hz, refused before any work, naming the file -------------

def test_a_clip_too_short_at_60_hz_is_refused_before_any_work(capsys, mocap, tmp_path):
    """Found: 5 frames at 120 fps made a 1-frame clip (3 frames at 60 Hz, less the first and last)."""
    short = _crop(mocap / CMU, tmp_path / "short.bvh", start=100, count=5)
    failed(capsys, 1, ["short.bvh: 5 frames at 120", "a 1-frame clip at 60 hz", "at least 3", "give it 9"],
           "synth", "--bvh", short, "--out", tmp_path / "o")
    assert not (tmp_path / "o").exists()
    enough = _crop(mocap / CMU, tmp_path / "enough.bvh", start=100, count=9)
    rc, _, err = cli(capsys, "synth", "--bvh", enough, "--out", tmp_path / "o")
    assert rc == 0 and _clip(tmp_path / "o")["imu"].shape[0] == 3, err[-1500:]


def test_a_3_frame_clip_names_its_file(capsys, mocap, tmp_path):
    """Found: a 3-frame 60 fps file made a 1-frame clip; the rule's message must name the file."""
    three = _crop(mocap / CC3, tmp_path / "three.bvh", start=50, count=3)
    failed(capsys, 1, ["three.bvh: 3 frames at 60", "at least 3", "give it 5"], "synth", "--bvh", three,
           "--out", tmp_path / "o")
    lines = (mocap / HDM / HDM_BD).read_bytes().decode("latin-1").splitlines()
    cut = lines.index("6")   # the header and frames 1-5 (120 fps: a 1-frame clip)
    (tmp_path / "HDM_bd_five.amc").write_text("\n".join(lines[:cut]) + "\n")
    (tmp_path / "HDM_bd.asf").write_bytes((mocap / HDM / "HDM_bd.asf").read_bytes())
    failed(capsys, 1, ["HDM_bd_five.amc: 5 frames at 120", "at least 3"], "synth", "--amc",
           tmp_path / "HDM_bd_five.amc", "--out", tmp_path / "o")


def test_check_length_counts_what_resampling_makes():
    for n, fps, ok in ((5, 120, False), (9, 120, True), (4, 60, False), (5, 60, True), (2, 30, False),
                       (3, 30, True), (7, 100, False), (8, 100, True)):
        assert (synthesis.frames_at_rate(n, fps) - 2 >= synthesis.MIN_FRAMES) == ok, (n, fps)
        if ok:
            synthesis.check_length(n, fps, "x.bvh")
        else:
            with pytest.raises(DualPoseError, match=r"x\.bvh: .* at least 3"):
                synthesis.check_length(n, fps, "x.bvh")


# --- item 9: motion in place ----------------------------------------------------------------------

def test_a_bvh_without_root_motion_is_said_and_recorded(capsys, mocap, tmp_path, cmu_clip):
    """Found: a BVH whose root has only rotation channels was taken for a root that stood."""
    from dualpose.model.root import rootmetrics
    still = _crop(mocap / CMU, tmp_path / "in_place.bvh", count=150, in_place=True)
    capsys.readouterr()
    clip = sources.clip_from_bvh(still)
    [line] = [ln for ln in capsys.readouterr().err.splitlines() if "in_place.bvh" in ln]   # one line for the file
    assert line.startswith("dualpose: note: in_place.bvh: units read as CMU units") and "no root motion" in line
    assert clip["source"]["root_motion"] is False and not rootmetrics.has_root_motion(clip)
    assert "root_motion" not in cmu_clip["source"] and rootmetrics.has_root_motion(cmu_clip)   # the walk, rooted
    saved = dict(clip, source={k: v for k, v in clip["source"].items() if k != "root_motion"})
    assert not rootmetrics.has_root_motion(saved)   # a clip saved without the flag: its root never moves
    rc, out, err = cli(capsys, "synth", "--bvh", still, "--out", tmp_path / "clips", "--json")   # synth keeps it too
    assert rc == 0, err[-1500:]
    [written] = json.loads(out.strip().splitlines()[-1])["files"]
    assert dataset.load_clip(written)["source"]["root_motion"] is False


@pytest.mark.slow   # the bundled model's evaluation, 12 s
def test_eval_skips_the_root_figures_of_a_bvh_without_root_motion(capsys, mocap, tmp_path):
    """Found: `eval --bvh` said the root walked 1.8 m while the truth stood."""
    still = _crop(mocap / "cmu_cgspeed_mb/05_06.bvh", tmp_path / "in_place.bvh", count=480, in_place=True)
    rc, out, err = cli(capsys, "eval", "--bvh", still, "--runs", 1, "--json")
    assert rc == 0, err[-1500:]
    [line] = [ln for ln in err.splitlines() if "in_place.bvh" in ln]   # one line for the file
    assert line.startswith("dualpose eval: note: in_place.bvh: units read as") and "no root motion" in line, line
    report = json.loads(out.strip().splitlines()[-1])
    assert report["no_root_motion"] == [str(still)] and "no root motion" in out
    assert report["translation_mm"] is None and report["translation_segments"] == 0
    assert report["foot_skate_mm_s"] is None and report["reconstruction_mm"] > 0


# --- item 12: truncated AMC, an ASF with a bone's block deleted ---------------------------------------

def test_a_truncated_amc_says_so(capsys, mocap, tmp_path):
    """Found: an AMC cut mid-line blamed the skeleton ("'lowern' is not a bone of ...")."""
    text = (mocap / HDM / HDM_BD).read_bytes().decode("latin-1")
    cut = text.rindex("lowerneck") + len("lowern")
    number = text[:cut].count("\n") + 1
    (tmp_path / "HDM_bd_cut.amc").write_text(text[:cut])
    (tmp_path / "HDM_bd.asf").write_bytes((mocap / HDM / "HDM_bd.asf").read_bytes())
    failed(capsys, 1, [f"HDM_bd_cut.amc is truncated at line {number}", "'lowern' is cut short", "again"],
           "synth", "--amc", tmp_path / "HDM_bd_cut.amc", "--out", tmp_path / "o")
    lines = text.splitlines()   # cut at a line's end: the last frame lacks bones
    (tmp_path / "HDM_bd_cut.amc").write_text("\n".join(lines[:-4]) + "\n")
    sk = asfamc.Skeleton(tmp_path / "HDM_bd.asf")
    with pytest.raises(DualPoseError, match=rf"HDM_bd_cut.amc is truncated at line {len(lines) - 4}.*lacks 4 bones"):
        asfamc.read_motion(tmp_path / "HDM_bd_cut.amc", sk)


def test_an_asf_with_a_bone_block_deleted_names_the_bone(capsys, mocap, tmp_path):
    """Found: it said "cannot read 'ltibia lfoot'"."""
    text = (mocap / HDM / "HDM_bd.asf").read_bytes().decode("latin-1")
    start = text.index("name lfoot")
    begin, end = text.rindex("begin", 0, start), text.index("end", start) + len("end")
    (tmp_path / "HDM_bd.asf").write_text(text[:begin] + text[end:], encoding="latin-1")
    (tmp_path / HDM_BD).write_bytes((mocap / HDM / HDM_BD).read_bytes())
    failed(capsys, 1, ["HDM_bd.asf, line", "bone 'lfoot' is used in :hierarchy but never defined in :bonedata"],
           "synth", "--amc", tmp_path / HDM_BD, "--out", tmp_path / "o")


# --- item 17: the unit and the height it gives -----------------------------------------------------

def test_the_unit_and_height_are_said_and_a_short_figure_warned(capsys, mocap, tmp_path):
    """Found: a skeleton 1000 units tall was read as millimetres, a 1 m figure, without a word."""
    normal = _crop(mocap / DAZ, tmp_path / "walk.bvh", count=60)
    tall = _crop(mocap / DAZ, tmp_path / "tall.bvh", count=60, scale=5.65)   # 1.77 m in cm: 1000 units
    rc, _, err = cli(capsys, "synth", "--bvh", normal, tall, "--out", tmp_path / "o")
    assert rc == 0, err[-1500:]
    [note] = _lines(err, "note")
    assert note.endswith("dualpose synth: note: walk.bvh: units read as centimetres, a figure about 1.77 m tall")
    [warning] = _lines(err, "warning")
    assert "dualpose synth: warning: tall.bvh: units read as millimetres, a figure about 1.00 m tall, " \
           "outside 1.2-2.2 m: unless the rig is a child's" in warning, warning
    assert len([ln for ln in err.splitlines() if "walk.bvh" in ln or "tall.bvh" in ln]) == 2   # one line a file

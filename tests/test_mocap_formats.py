"""BVH units from the skeleton's size, and ASF/AMC import checked against the ASF formulas."""
import math

import pytest
from dualpose.addon.blender import mocap as mocap_io
from dualpose.addon.blender import sensors, synth
from dualpose.addon.formats import asfamc, units
from dualpose.model.base.errors import DualPoseError

pytestmark = pytest.mark.usefixtures("registered")

DAZ = "cmu_daz_przestr/08_01.bvh"
FRAMES = 150


def _scaled_copy(src, dst, factor, frames=FRAMES):
    """``src`` with every OFFSET and position channel times ``factor``: the same motion in
    another unit (the first ``frames`` frames)."""
    text = src.read_text()
    hierarchy, motion = text.split("MOTION", 1)
    columns = mocap_io._channels(hierarchy)
    out = []
    for line in hierarchy.split("\n"):
        words = line.split()
        if words and words[0] == "OFFSET":
            line = line[:line.index("OFFSET")] + "OFFSET " + " ".join(repr(float(v) * factor) for v in words[1:])
        out.append(line)
    rows = [ln for ln in motion.split("\n")[1:] if ln.strip() and not ln.lstrip().startswith("Frame")]
    scaled = []
    for row in rows[:frames]:
        values = [float(v) for v in row.split()]
        scaled.append(" ".join(repr(v * factor if "position" in columns[k][1] else v) for k, v in enumerate(values)))
    frame_time = [ln for ln in motion.split("\n") if ln.startswith("Frame Time")][0]
    dst.write_text("\n".join(out) + f"MOTION\nFrames: {len(scaled)}\n{frame_time}\n" + "\n".join(scaled) + "\n")
    return dst


def _clip(path):
    obj, fps = mocap_io.import_bvh(path)
    sensors.place(obj, 6)
    return synth.synthesize(obj, fps=fps, source={"file": str(path)})


def test_the_same_motion_in_five_units_gives_one_clip(scene, mocap, tmp_path):
    # The Daz file is in cm: scale it into m, mm, inches and CMU units.
    clips = {}
    for unit, metres in units.UNITS.items():
        path = _scaled_copy(mocap / DAZ, tmp_path / f"08_01_{unit}.bvh", 0.01 / metres)
        scene_clip = _clip(path)
        assert scene_clip["source"]["unit"] == unit
        clips[unit] = scene_clip
    ref = clips["cm"]
    for unit, clip in clips.items():
        assert clip["joints"].shape == ref["joints"].shape
        assert (clip["joints"] - ref["joints"]).abs().max() < 1e-4, unit
        assert (clip["imu"][..., 9:12] - ref["imu"][..., 9:12]).abs().max() < 1e-4, unit
    # and it is a person: the head about 1.5 m up, the pelvis moving like a walker's
    assert 1.3 < ref["joints"][:, 15, 2].max() < 2.0


def test_a_real_metre_file(scene, mocap):
    path = mocap / "cmu_daz_salsa_metres/60_07_scaled.bvh"
    assert mocap_io.bvh_unit(path) == ("m", 1.0)
    obj, fps = mocap_io.import_bvh(path)
    sensors.place(obj, 6)
    clip = synth.synthesize(obj, fps=fps, frames=range(1, 241))
    head = clip["joints"][:, 15, 2]
    assert 0.9 < head.median() < 1.6           # metres, not 1.1 cm
    pelvis = clip["imu"][:, 0, 9:12].norm(dim=-1)
    assert 0.2 < pelvis.median() < 10.0        # m/s², not 100x too small


def test_cgspeed_files_keep_cmu_units(mocap):
    assert mocap_io.bvh_unit(mocap / "cmu_cgspeed_mb/02_01.bvh")[0] == "cmu"
    assert mocap_io.bvh_unit(mocap / "cmu_iclone_cc3/001_08.bvh")[0] == "cm"
    assert mocap_io.bvh_unit(mocap / "bandai_namco_nc/dataset-1_bow_active_001.bvh")[0] == "cm"


def test_a_skeleton_no_unit_makes_human_is_refused(mocap, tmp_path):
    path = _scaled_copy(mocap / DAZ, tmp_path / "giant.bvh", 1e4, frames=5)   # a 15 km tall "cm" rig
    with pytest.raises(DualPoseError, match=r"giant.bvh: the skeleton is about 1.8e\+06 file units tall"):
        mocap_io.bvh_unit(path)


def test_span_is_orientation_free():
    # a Y: root -> three limbs of 1, 2 and 3, one of them bent
    parents = [-1, 0, 1, 0, 3, 0]
    offsets = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 2, 0), (0, 0, 0), (0, 0, -3)]
    assert units.span(parents, offsets) == pytest.approx(5.0)
    # a dummy root's placement offset is not a segment
    assert units.span([-1, 0] + [p + 1 for p in parents[1:]], [(0, 0, 0), (0, 0, 500)] + offsets[1:]) \
        == pytest.approx(5.0)


# ---- ASF/AMC ------------------------------------------------------------------------------

def _rot(axis, degrees):
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    return {"X": [[1, 0, 0], [0, c, -s], [0, s, c]], "Y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
            "Z": [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]


def _mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def _apply(m, v):
    return [sum(m[i][k] * v[k] for k in range(3)) for i in range(3)]


def _transpose(m):
    return [list(r) for r in zip(*m, strict=True)]


def _hand_fk(asf_path, amc_path, frame):
    """Joint positions (ASF units, Y up) of one AMC frame, by the ASF formulas written out:
    L = C·M·C⁻¹ with C from ``axis`` (in its order) and M from the dofs (in theirs), G = G_parent·L,
    a bone's end = its start + G·direction·length; the root at its translation."""
    lines = [ln.split("#")[0] for ln in asf_path.read_bytes().decode("latin-1").splitlines()]
    bones, parent, section, cur = {"root": {"dir": [0, 0, 0], "len": 0, "axis": ([0, 0, 0], "XYZ"),
                                            "dof": ["tx", "ty", "tz", "rx", "ry", "rz"]}}, {}, None, None
    for ln in lines:
        w = ln.split()
        if not w:
            continue
        if w[0].startswith(":"):
            section = w[0]
            continue
        if section == ":root" and w[0] == "order":
            bones["root"]["dof"] = [x.lower() for x in w[1:]]
        if section == ":root" and w[0] == "orientation":
            bones["root"]["axis"] = ([float(x) for x in w[1:4]], bones["root"]["axis"][1])
        if section == ":root" and w[0] == "axis":
            bones["root"]["axis"] = (bones["root"]["axis"][0], w[1])
        if section == ":bonedata":
            if w[0] == "begin":
                cur = {"dof": []}
            elif w[0] == "name":
                bones[w[1]] = cur
            elif w[0] == "direction":
                cur["dir"] = [float(x) for x in w[1:4]]
            elif w[0] == "length":
                cur["len"] = float(w[1])
            elif w[0] == "axis":
                cur["axis"] = ([float(x) for x in w[1:4]], w[4])
            elif w[0] == "dof":
                cur["dof"] = w[1:]
        if section == ":hierarchy" and w[0] not in ("begin", "end"):
            for child in w[1:]:
                parent[child] = w[0]
    values, current = {}, None
    for ln in amc_path.read_bytes().decode("latin-1").splitlines():
        w = ln.split()
        if not w or w[0].startswith((":", "#")):
            continue
        if len(w) == 1 and w[0].isdigit():
            current = int(w[0])
        elif current == frame:
            values[w[0]] = [float(x) for x in w[1:]]
    glob, start, end = {}, {}, {}
    for name in ["root"] + list(parent):   # the hierarchy lists parents before children
        b = bones[name]
        angles, order = b["axis"]
        c = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
        for ax in order:   # applied first to last: C = R_last ... R_first
            c = _mul(_rot(ax, angles["XYZ".index(ax)]), c)
        m = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
        trans = [0.0, 0.0, 0.0]
        for d, v in zip(b["dof"], values.get(name, [0.0] * len(b["dof"])), strict=True):
            if d.startswith("r"):
                m = _mul(_rot(d[1].upper(), v), m)
            else:
                trans["xyz".index(d[1])] = v
        local = _mul(_mul(c, m), _transpose(c))
        if name == "root":
            glob[name], start[name] = local, trans
        else:
            glob[name] = _mul(glob[parent[name]], local)
            start[name] = end[parent[name]]
        tip = _apply(glob[name], [x * b["len"] for x in b["dir"]])
        end[name] = [s + t for s, t in zip(start[name], tip, strict=True)]
    return start, end


@pytest.mark.parametrize("asf, amc", [("cmu_asfamc_fairmotion/11.asf", "cmu_asfamc_fairmotion/11_01.amc"),
                                      ("hdm05_asfamc/HDM_dg.asf", "hdm05_asfamc/HDM_dg_kickLFront1Reps_013_120.amc")])
def test_amc_joints_equal_the_asf_formulas(scene, mocap, asf, amc):
    obj, fps = mocap_io.import_mocap(mocap / amc)   # the skeleton found beside the motion
    assert fps == 120 and obj["dualpose_unit"] == "cmu"
    frame = 37
    start, end = _hand_fk(mocap / asf, mocap / amc, frame)
    scene.frame_set(frame)
    worst = 0.0
    for name in ("lfemur", "rtibia", "lfoot", "head", "lhumerus", "rradius", "rwrist", "upperback"):
        bone = obj.pose.bones[name]
        for blender, hand in ((obj.matrix_world @ bone.head, start[name]), (obj.matrix_world @ bone.tail, end[name])):
            # BVH Y up -> Blender Z up, ASF units -> metres
            expected = [hand[0] * units.CMU, -hand[2] * units.CMU, hand[1] * units.CMU]
            worst = max(worst, max(abs(a - b) for a, b in zip(blender, expected, strict=True)))
    assert worst < 1e-4


def test_amc_synthesizes_with_its_licence(scene, mocap):
    from dualpose.addon.blender import sources
    path = mocap / "hdm05_asfamc/HDM_bk_sneak2StepsLStart_006_120.AMC"   # upper-case extension
    clip = sources.clip_from_bvh(path, 6)
    assert clip["source"]["licence"] == "CC-BY-SA" and clip["source"]["unit"] == "cmu"
    assert clip["imu"].shape[1:] == (6, 15) and clip["imu"].isfinite().all()
    assert 1.2 < clip["joints"][:, 15, 2].max() < 2.0


def test_asf_reads_units_order_axis_and_dofs(mocap):
    sk = asfamc.Skeleton(mocap / "hdm05_asfamc/HDM_bd.asf")   # Latin-1 bytes in its header
    assert sk.metres == pytest.approx(units.CMU)
    assert sk.bones["root"].dof == ["tx", "ty", "tz", "rx", "ry", "rz"]
    assert sk.bones["lfemur"].axis == (0.0, 0.0, 20.0) and sk.bones["lfemur"].axis_order == "XYZ"
    assert sk.bones["lfemur"].dof == ["rx", "ry", "rz"] and sk.bones["lfemur"].parent == "lhipjoint"


def test_bad_asf_amc_get_one_line(mocap, tmp_path):
    amc = tmp_path / "x_01.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n")
    with pytest.raises(DualPoseError, match="no .asf skeleton found beside it"):
        asfamc.skeleton_for(amc)
    sk = asfamc.Skeleton(mocap / "cmu_asfamc_fairmotion/11.asf")
    amc.write_text(":DEGREES\n1\nroot 0 0 0 0 0 0\nwing 1 2 3\n")
    with pytest.raises(DualPoseError, match="'wing' is not a bone of 11.asf"):
        asfamc.read_motion(amc, sk)
    amc.write_text(":DEGREES\n1\nroot 0 0 0 0 0 nan\n")
    with pytest.raises(DualPoseError, match="bone root needs 6 finite values"):
        asfamc.read_motion(amc, sk)
    bad = tmp_path / "bad.asf"
    bad.write_text(":units\n  length 0.45\n")
    with pytest.raises(DualPoseError, match="no :bonedata and :hierarchy"):
        asfamc.Skeleton(bad)

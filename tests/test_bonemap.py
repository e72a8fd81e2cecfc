"""Bone auto-mapping on real BVH rigs, a generated Rigify rig and synthetic name sets."""
import json
import subprocess

import pytest
from dualpose.model.base import skeleton
from dualpose.model.synthesis import bonemap


def import_bones(path):
    import bpy
    bpy.ops.import_anim.bvh(filepath=str(path))
    return bpy.context.object


def bone_tuples(arm):
    return [(b.name, b.parent.name if b.parent else None, tuple(b.head_local), tuple(b.tail_local))
            for b in arm.data.bones]


def sided(left, right, **centre):
    """Expected map from left-side names (right side by a substitution)."""
    out = dict(centre)
    for j, name in left.items():
        out[f"left_{j}"] = name
        out[f"right_{j}"] = right(name) if name else None
    return out


def check(got, want):
    for joint, bone in want.items():
        assert got[joint] == bone, f"{joint}: got {got[joint]!r}, want {bone!r}"
    for joint in bonemap.REQUIRED:
        assert got[joint] is not None


CMU = sided(dict(hip="LeftUpLeg", knee="LeftLeg", ankle="LeftFoot", foot="LeftToeBase", collar="LeftShoulder",
                 shoulder="LeftArm", elbow="LeftForeArm", wrist="LeftHand"),
            lambda n: n.replace("Left", "Right"),
            pelvis="Hips", spine1="LowerBack", spine2="Spine", spine3="Spine1", neck="Neck", head="Head")
CC3 = sided(dict(hip="CC_Base_L_Thigh", knee="CC_Base_L_Calf", ankle="CC_Base_L_Foot",
                 foot="CC_Base_L_ToeBase", collar="CC_Base_L_Clavicle", shoulder="CC_Base_L_Upperarm",
                 elbow="CC_Base_L_Forearm", wrist="CC_Base_L_Hand"),
            lambda n: n.replace("_L_", "_R_"),
            pelvis="CC_Base_Pelvis", spine1="CC_Base_Waist", spine2="CC_Base_Spine01",
            spine3="CC_Base_Spine02", neck="CC_Base_NeckTwist01", head="CC_Base_Head")
DAZ = sided(dict(hip="lThigh", knee="lShin", ankle="lFoot", foot=None, collar="lCollar", shoulder="lShldr",
                 elbow="lForeArm", wrist="lHand"),
            lambda n: "r" + n[1:],
            pelvis="hip", spine1="abdomen", spine2="chest", spine3="chest", neck="neck", head="head")
BANDAI = sided(dict(hip="UpperLeg_L", knee="LowerLeg_L", ankle="Foot_L", foot="Toes_L", collar="Shoulder_L",
                    shoulder="UpperArm_L", elbow="LowerArm_L", wrist="Hand_L"),
               lambda n: n[:-1] + "R",
               pelvis="Hips", spine1="Spine", spine2="Chest", spine3="Chest", neck="Neck", head="Head")


@pytest.mark.slow   # about 2 s a rig: the fast tier stays under 3 minutes
@pytest.mark.parametrize("rel, want", [
    ("cmu_cgspeed_mb/02_01.bvh", CMU),                       # S1
    ("cmu_cgspeed_mb/01_01.bvh", CMU),                       # S0
    ("cmu_fbx2bvh_isaacgym/49_08.bvh", CMU),                 # S9
    ("cmu_iclone_cc3/001_08.bvh", CC3),                      # S2, 100 bones
    ("cmu_iclone_cc3/002_01.bvh", CC3),                      # S3, 101 bones
    ("cmu_daz_aclstm/martial_04.bvh", DAZ),                  # S4, 43 bones
    ("cmu_daz21_humanrobotgym/62_01.bvh", DAZ),              # S8, 21 bones
    ("bandai_namco_nc/dataset-1_dash_normal_001.bvh", BANDAI),  # S6, 22 bones
])
def test_real_bvh(scene, mocap, rel, want):
    check(bonemap.detect(bone_tuples(import_bones(mocap / rel))), want)


def test_mixamo_names(scene, mocap):
    arm = import_bones(mocap / "cmu_cgspeed_mb/02_01.bvh")
    rename = {"LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Spine2"}
    for cmu in list(CMU.values()) + ["Neck1"]:
        new = rename.get(cmu, cmu)
        arm.data.bones[cmu].name = "mixamorig:" + new
    want = {j: "mixamorig:" + rename.get(b, b) if b else None for j, b in CMU.items()}
    check(bonemap.detect(bone_tuples(arm)), want)


def renamed(arm):
    """CMU bones renamed bone_000...; returns (tuples, old->new)."""
    names = {b.name: f"bone_{i:03d}" for i, b in enumerate(arm.data.bones)}
    for old, new in names.items():
        arm.data.bones[old].name = new
    return bone_tuples(arm), names


def test_topology_fallback(scene, mocap):
    bones, names = renamed(import_bones(mocap / "cmu_cgspeed_mb/02_01.bvh"))
    want = {j: names[b] if b else None for j, b in CMU.items()}
    check(bonemap.detect(bones), want)
    # the same rig turned to face +Y: its left is now on -X, found from the toes
    turned = [(n, p, (-h[0], -h[1], h[2]), (-t[0], -t[1], t[2])) for n, p, h, t in bones]
    check(bonemap.detect(turned), want)


RIGIFY_SCRIPT = """
import bpy, json, os, sys
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.preferences.addon_enable(module='rigify')
bpy.ops.object.armature_human_metarig_add()
bpy.ops.pose.rigify_generate()
rig = bpy.data.objects['rig']
out = [(b.name, b.parent.name if b.parent else None, tuple(b.head_local), tuple(b.tail_local))
       for b in rig.data.bones]
sys.stdout.write('BONES' + json.dumps(out) + '\\n')
sys.stdout.flush()
os._exit(0)  # bpy 4.5 deadlocks in its exit handlers after rigify_generate
"""


@pytest.mark.slow
def test_rigify(python):
    # a subprocess, because the exit-time deadlock would hang pytest itself
    run = subprocess.run([python, "-c", RIGIFY_SCRIPT], capture_output=True, text=True, timeout=120)
    line = next(x for x in run.stdout.splitlines() if x.startswith("BONES"))
    bones = json.loads(line[5:])
    want = sided(dict(hip="DEF-thigh.L", knee="DEF-shin.L", ankle="DEF-foot.L", foot="DEF-toe.L",
                      collar="DEF-shoulder.L", shoulder="DEF-upper_arm.L", elbow="DEF-forearm.L",
                      wrist="DEF-hand.L"),
                 lambda n: n[:-1] + "R",
                 pelvis="DEF-spine", spine1="DEF-spine.001", spine2="DEF-spine.002", spine3="DEF-spine.003",
                 neck="DEF-spine.004", head="DEF-spine.006")
    check(bonemap.detect(bones), want)


# ---- synthetic rigs from the canonical T-pose, named per family ----

def positions():
    pos = []
    for i, off in enumerate(skeleton.OFFSETS):
        base = pos[skeleton.PARENTS[i]] if skeleton.PARENTS[i] >= 0 else (0.0, 0.0, 1.0)
        pos.append(tuple(b + o for b, o in zip(base, off, strict=True)))
    return dict(zip(skeleton.JOINTS, pos, strict=True))


def synthetic(names, extra=()):
    """Bones for canonical joints named by `names` (joint -> bone), plus `extra`
    (name, parent, head) leaves; tails point at the segment child."""
    pos = positions()
    bones = []
    for i, joint in enumerate(skeleton.JOINTS):
        par = skeleton.JOINTS[skeleton.PARENTS[i]] if skeleton.PARENTS[i] >= 0 else None
        child = skeleton.SEGMENT_CHILD.get(joint)
        leaf = skeleton.LEAF_DIRECTIONS.get(joint, (0, 0, 1))
        tail = pos[child] if child else tuple(h + 0.08 * d for h, d in zip(pos[joint], leaf, strict=True))
        bones.append([names[joint], names[par] if par else None, pos[joint], tail])
    for name, parent, head in extra:
        bones.append([name, parent, head, (head[0], head[1], head[2] + 0.03)])
    return [tuple(b) for b in bones]


def insert(bones, name, parent, child):
    """A bone between parent and child (at the child's head), the child re-parented to it."""
    head = next(b[2] for b in bones if b[0] == child)
    out = [(n, name if n == child else p, h, t) for n, p, h, t in bones]
    return out + [(name, parent, head, head)]


SMPL = {j: j for j in skeleton.JOINTS}


def smpl_variant(prefix):
    def fix(j):
        side, _, rest = j.partition("_")
        if side in ("left", "right") and rest:
            return f"{prefix}{side[0].upper()}_{rest.capitalize()}"
        return prefix + j.capitalize()
    return {j: fix(j) for j in skeleton.JOINTS}


def test_smpl_names():
    pos = positions()
    extra = [("left_hand", "left_wrist", pos["left_wrist"]),
             ("right_hand", "right_wrist", pos["right_wrist"])]
    check(bonemap.detect(synthetic(SMPL, extra)), SMPL)


def test_smplx_names():
    pos = positions()
    extra = [("jaw", "head", pos["head"]), ("left_eye_smplhf", "head", pos["head"]),
             ("right_eye_smplhf", "head", pos["head"])]
    for side in ("left", "right"):
        for f in ("index", "middle", "thumb"):
            extra.append((f"{side}_{f}1", f"{side}_wrist", pos[f"{side}_wrist"]))
    check(bonemap.detect(synthetic(SMPL, extra)), SMPL)


@pytest.mark.parametrize("prefix", ["", "m_avg_", "f_avg_"])
def test_smpl_capitalised_names(prefix):
    names = smpl_variant(prefix)
    pos = positions()
    extra = [(f"{prefix}L_Hand", names["left_wrist"], pos["left_wrist"]),
             (f"{prefix}R_Hand", names["right_wrist"], pos["right_wrist"])]
    assert names["left_knee"] == f"{prefix}L_Knee" and names["spine1"] == f"{prefix}Spine1"
    check(bonemap.detect(synthetic(names, extra)), names)


def family(left, centre, right):
    """joint -> name for a family given its left-side and centre names."""
    names = dict(centre)
    for j, n in left.items():
        names[f"left_{j}"], names[f"right_{j}"] = n, right(n)
    return names


def test_unreal_names():
    names = family(dict(hip="thigh_l", knee="calf_l", ankle="foot_l", foot="ball_l", collar="clavicle_l",
                        shoulder="upperarm_l", elbow="lowerarm_l", wrist="hand_l"),
                   dict(pelvis="pelvis", spine1="spine_01", spine2="spine_03", spine3="spine_05",
                        neck="neck_01", head="head"),
                   lambda n: n[:-1] + "r")
    bones = synthetic(names)
    bones = insert(bones, "spine_02", "spine_01", "spine_03")
    bones = insert(bones, "spine_04", "spine_03", "spine_05")
    bones = insert(bones, "root", None, "pelvis")
    pos = positions()
    for s in "lr":
        side = "left" if s == "l" else "right"
        bones += [(f"upperarm_twist_01_{s}", f"upperarm_{s}", pos[f"{side}_shoulder"], pos[f"{side}_elbow"]),
                  (f"thigh_twist_01_{s}", f"thigh_{s}", pos[f"{side}_hip"], pos[f"{side}_knee"]),
                  (f"ik_foot_{s}", "root", pos[f"{side}_ankle"], pos[f"{side}_foot"])]
    check(bonemap.detect(bones), names)


def test_vrm_names():
    names = family(dict(hip="J_Bip_L_UpperLeg", knee="J_Bip_L_LowerLeg", ankle="J_Bip_L_Foot",
                        foot="J_Bip_L_ToeBase", collar="J_Bip_L_Shoulder", shoulder="J_Bip_L_UpperArm",
                        elbow="J_Bip_L_LowerArm", wrist="J_Bip_L_Hand"),
                   dict(pelvis="J_Bip_C_Hips", spine1="J_Bip_C_Spine", spine2="J_Bip_C_Chest",
                        spine3="J_Bip_C_UpperChest", neck="J_Bip_C_Neck", head="J_Bip_C_Head"),
                   lambda n: n.replace("_L_", "_R_"))
    check(bonemap.detect(synthetic(names)), names)


def test_unity_names():
    names = family(dict(hip="LeftUpperLeg", knee="LeftLowerLeg", ankle="LeftFoot", foot="LeftToes",
                        collar="LeftShoulder", shoulder="LeftUpperArm", elbow="LeftLowerArm",
                        wrist="LeftHand"),
                   dict(pelvis="Hips", spine1="Spine", spine2="Chest", spine3="UpperChest", neck="Neck",
                        head="Head"),
                   lambda n: n.replace("Left", "Right"))
    check(bonemap.detect(synthetic(names)), names)


def test_split_name_tokens():
    cases = {"mixamorig:LeftForeArm": ("left", "forearm"), "lShin": ("left", "shin"),
             "rForeArm": ("right", "forearm"), "UpperLeg_L": ("left", "upperleg"), "L_Knee": ("left", "knee"),
             "thigh_r": ("right", "thigh"), "DEF-upper_arm.L": ("left", "upperarm"),
             "DEF-upper_arm.L.001": ("left", "upperarm001"), "CC_Base_R_Calf": ("right", "calf"),
             "J_Bip_C_Hips": (None, "hips"), "lfemur": ("left", "femur"), "hip": (None, "hip"),
             "LHipJoint": ("left", "hipjoint")}
    for name, want in cases.items():
        assert bonemap.split_name(name) == want, name


def test_not_humanoid_chain():
    bones = [("a", None, (0, 0, 0), (0, 0, 1)), ("b", "a", (0, 0, 1), (0, 0, 2)),
             ("c", "b", (0, 0, 2), (0, 0, 3))]
    with pytest.raises(bonemap.BoneMapError, match="not a humanoid armature"):
        bonemap.detect(bones)


def test_not_humanoid_quadruped():
    bones = [("b0", None, (0, 0, 1), (0, -1, 1)), ("b1", "b0", (0, -1, 1), (0, -1.3, 1.3)),
             ("b2", "b1", (0, -1.3, 1.3), (0, -1.5, 1.4)), ("b3", "b0", (0, 0, 1), (0, 0.6, 1.1))]
    for k, (x, y) in enumerate(((0.2, 0), (-0.2, 0), (0.2, -1), (-0.2, -1))):
        top = "b0" if y == 0 else "b1"
        bones += [(f"l{k}a", top, (x, y, 1), (x, y, 0.5)), (f"l{k}b", f"l{k}a", (x, y, 0.5), (x, y, 0.1)),
                  (f"l{k}c", f"l{k}b", (x, y, 0.1), (x, y - 0.1, 0))]
    with pytest.raises(bonemap.BoneMapError, match="not a humanoid armature") as err:
        bonemap.detect(bones)
    assert "DualPose panel" in str(err.value) and err.value.missing


def test_sites_from_map():
    jm = bonemap.detect(synthetic(SMPL))
    sites = bonemap.sites_from_map(jm, skeleton.layout(6))
    assert sites == {"pelvis": "pelvis", "head": "head", "left_wrist": "left_elbow",
                     "right_wrist": "right_elbow", "left_ankle": "left_knee", "right_ankle": "right_knee"}


def test_missing_sites_message():
    jm = dict(bonemap.detect(synthetic(SMPL)), left_collar=None, right_collar=None)
    with pytest.raises(bonemap.BoneMapError) as err:
        bonemap.sites_from_map(jm, skeleton.layout(12) + ("bogus",))
    assert err.value.missing == ["left_shoulder", "right_shoulder", "bogus"]
    msg = str(err.value)
    assert "left_shoulder" in msg and "bogus" in msg and "DualPose panel" in msg and "--blend" in msg


def test_missing_joint_message():
    err = bonemap.BoneMapError(["left_knee", "head"])
    assert err.missing == ["left_knee", "head"]
    assert "left_knee, head" in str(err) and "DualPose panel" in str(err)

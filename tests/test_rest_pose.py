"""Any rest pose: a BVH rewritten with random rest rotations synthesizes as the original does.

The rewriter turns each joint's frame by a random rotation R_j: its children's OFFSETs become
R_j^T o, and each frame's channels L'_j = R_parent^T L_j R_j, so that every joint's world
position and motion stay those of the original while the zero pose becomes a random contortion
(as ACCAD's is). Twist about a segment is not in the joint positions, so the rewritten file keeps
the original's reference as a frame of its motion: cgspeed's and Daz's rests lead the take as
its first frame (the zero pose, the reference the original's rest gives), CC3's first frame is
already its reference (its rest is not a T-pose either).
"""
import math
import random

import bpy
import pytest
import torch
from dualpose.addon.blender import mocap as importer
from dualpose.addon.blender import rig, sampling, sensors, synth
from dualpose.addon.blender.binding import Binding
from dualpose.model.base import retarget, rotations, skeleton
from dualpose.model.base.errors import DualPoseError

pytestmark = pytest.mark.usefixtures("registered")

class Joint:
    def __init__(self, name, parent):
        self.name, self.parent = name, parent
        self.offset, self.channels, self.end = None, [], None


def parse(text):
    """(joints in file order, header lines before MOTION's data, frames as float lists)."""
    lines = text.splitlines()
    joints, stack, pending = [], [], None
    i = 0
    while not lines[i].strip().startswith("MOTION"):
        words = lines[i].split()
        if words and words[0] in ("ROOT", "JOINT"):
            pending = Joint(words[1], stack[-1] if stack else None)
            joints.append(pending)
        elif words and words[0] == "End":
            pending = "end"
        elif words and words[0] == "{":
            stack.append(pending if pending != "end" else stack[-1])
        elif words and words[0] == "}":
            stack.pop()
        elif words and words[0] == "OFFSET":
            off = [float(v) for v in words[1:4]]
            if pending == "end":
                stack[-1].end = off
            else:
                pending.offset = off
        elif words and words[0] == "CHANNELS":
            pending.channels = words[2:]
        i += 1
    frames = [[float(v) for v in ln.split()] for ln in lines[i + 3:] if ln.strip()]
    return joints, lines[i:i + 3], frames


def random_turns(joints, rng):
    """A random rotation of 60-180 degrees for each joint. The root and the legs (joints whose
    subtree reaches below the root at rest) turn about the file's up axis (Y) only, so the thighs
    still point down, as ACCAD's do: the rest is unusable for its upper body alone."""
    height, lowest = {}, {}
    for j in joints:
        height[j.name] = j.offset[1] + (height[j.parent.name] if j.parent else 0.0)
        lowest[j.name] = height[j.name] + min(0.0, j.end[1] if j.end else 0.0)
    for j in reversed(joints):   # children after their parents in file order
        if j.parent:
            lowest[j.parent.name] = min(lowest[j.parent.name], lowest[j.name])
    turns = {}
    for j in joints:
        axis = torch.nn.functional.normalize(torch.tensor([rng.gauss(0, 1) for _ in range(3)]), dim=0).tolist()
        if j.parent is None or lowest[j.name] < height[joints[0].name] - 1e-6:
            axis = (0.0, 1.0, 0.0)
        turns[j.name] = rotations.matrix_from_axis_angle(torch.tensor(axis, dtype=torch.float64)
                                                         * rng.uniform(math.radians(60), math.pi))
    return turns


def axis_turn(axis, radians):
    c, s = math.cos(radians), math.sin(radians)
    i, j = [k for k in range(3) if k != axis]
    m = torch.eye(3, dtype=torch.float64)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m if axis != 1 else m.T   # Y: z -> x is the positive turn


def from_channels(axes, degrees):
    """R = R_a(d_a) R_b(d_b) R_c(d_c) for BVH rotation channels listed a, b, c (outermost first)."""
    m = torch.eye(3, dtype=torch.float64)
    for axis, d in zip(axes, degrees, strict=True):
        m = m @ axis_turn(axis, math.radians(d))
    return m


def to_channels(axes, m):
    """The inverse of from_channels in float64 (a Tait-Bryan order: three different axes)."""
    i, j, k = axes
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    b = math.asin(max(-1.0, min(1.0, s * float(m[i, k]))))
    a = math.atan2(-s * float(m[j, k]), float(m[k, k]))
    c = math.atan2(-s * float(m[i, j]), float(m[i, i]))
    return [math.degrees(a), math.degrees(b), math.degrees(c)]


def write(joints, motion_head, frames, turn):
    """The BVH text with joint j's frame turned by turn[j] (3x3, float64)."""
    out, depth = ["HIERARCHY"], 0
    children = {j.name: [k for k in joints if k.parent is j] for j in joints}

    def vec(v):
        return " ".join(f"{x:.6f}" for x in v)

    def emit(j):
        nonlocal depth
        pad = "  " * depth
        offset = j.offset if j.parent is None else (turn[j.parent.name].T @ torch.tensor(j.offset).double()).tolist()
        out.append(f"{pad}{'ROOT' if j.parent is None else 'JOINT'} {j.name}")
        out.append(pad + "{")
        out.append(f"{pad}  OFFSET {vec(offset)}")
        out.append(f"{pad}  CHANNELS {len(j.channels)} {' '.join(j.channels)}")
        depth += 1
        for k in children[j.name]:
            emit(k)
        if j.end is not None:
            end = (turn[j.name].T @ torch.tensor(j.end, dtype=torch.float64)).tolist()
            out.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET {vec(end)}", pad + "  }"])
        depth -= 1
        out.append(pad + "}")

    emit(joints[0])
    out.extend(motion_head)
    for values in frames:
        row, k = [], 0
        for j in joints:
            chans = values[k:k + len(j.channels)]
            k += len(j.channels)
            named = dict(zip(j.channels, chans, strict=True))
            parent_turn = turn[j.parent.name] if j.parent else torch.eye(3, dtype=torch.float64)
            rot = [c for c in j.channels if c.endswith("rotation")]
            axes = ["XYZ".index(c[0]) for c in rot]
            local = from_channels(axes, [named[c] for c in rot])
            new = dict(zip(rot, to_channels(axes, parent_turn.T @ local @ turn[j.name]), strict=True))
            pos = torch.tensor([named.get(a + "position", 0.0) for a in "XYZ"], dtype=torch.float64)
            if j.parent is not None:   # a child's position channels are in its parent's frame
                pos = parent_turn.T @ pos
            for c in j.channels:
                row.append(float(pos["XYZ".index(c[0])]) if c.endswith("position") else new[c])
        out.append(" ".join(f"{v:.6f}" for v in row))
    return "\n".join(out) + "\n"


def rest_first(joints, motion_head, frames):
    """The take led by the rig's zero pose (the root where the take starts)."""
    zero = []
    for j in joints:
        zero += [frames[0][len(zero)] if c.endswith("position") and j.parent is None else 0.0 for c in j.channels]
    count = int(motion_head[1].split()[1])
    return [motion_head[0], f"Frames: {count + 1}", motion_head[2]], [zero] + frames


def rotations_angle(m):
    """Degrees each rotation [..., 3, 3] turns."""
    return ((m.double().diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1).acos().rad2deg()


def synthesized(path):
    obj, fps = importer.import_bvh(path)
    sensors.place(obj, 6)
    return Binding(obj), synth.synthesize(obj, fps=fps)


@pytest.mark.parametrize("rel, lead_with_rest", [
    pytest.param("cmu_cgspeed_mb/02_01.bvh", True, marks=pytest.mark.slow),
    pytest.param("cmu_daz_przestr/09_03.bvh", True, marks=pytest.mark.slow),   # 3-6 s each: the fast tier
    pytest.param("cmu_iclone_cc3_extra/006_09.bvh", False, marks=pytest.mark.slow)])
def test_random_rest_rotations_synthesize_as_the_original(scene, mocap, tmp_path, rel, lead_with_rest):
    joints, head, frames = parse((mocap / rel).read_text())
    frames = frames[:240]
    head = [head[0], f"Frames: {len(frames)}", head[2]]
    if lead_with_rest:
        head, frames = rest_first(joints, head, frames)
    rng = random.Random(7)
    identity = {j.name: torch.eye(3, dtype=torch.float64) for j in joints}
    turned = random_turns(joints, rng)
    (tmp_path / "original.bvh").write_text(write(joints, head, frames, identity))
    (tmp_path / "turned.bvh").write_text(write(joints, head, frames, turned))
    b0, original = synthesized(tmp_path / "original.bvh")
    b1, rewritten = synthesized(tmp_path / "turned.bvh")
    assert b1.reference_pose.startswith("first frame of")   # the rest was unusable
    assert "thighs" not in b1.reference_pose or not lead_with_rest
    assert b0.reference_pose.startswith("rest" if lead_with_rest else "first frame")
    assert original["imu"].shape == rewritten["imu"].shape
    for key in ("joints", "rotations", "root"):
        assert (original[key] - rewritten[key]).abs().max() < 1e-4, key
    assert (original["imu"][..., :9] - rewritten["imu"][..., :9]).abs().max() < 1e-4
    # Accelerations and rates differentiate float32 positions: the same bound relative to their range.
    for part in (slice(9, 12), slice(12, 15)):
        scale = float(original["imu"][..., part].abs().max())
        assert (original["imu"][..., part] - rewritten["imu"][..., part]).abs().max() < 1e-4 * max(scale, 1.0)


def test_a_rig_upside_down_is_refused_in_one_line(scene, mocap):
    obj, fps = importer.import_bvh(mocap / "cmu_cgspeed_mb/02_01.bvh")
    obj.rotation_euler = (math.pi, 0.0, 0.0)   # a Y-up file read as Z-up the other way round
    bpy.context.view_layer.update()
    with pytest.raises(DualPoseError, match=r"'02_01' does not map onto a human skeleton: its head is its lowest "
                                            r"joint, below the pelvis, in 100% of the frames"):
        sensors.place(obj, 6)   # placing, a bake and a live run bind the rig first: the reference is checked
    binding = Binding.__new__(Binding)   # the clip-wide check, on the motion: Blender's own evaluation
    binding.obj, binding.mapped, binding.reference_pose = obj, [True] * 22, "rest"
    names = [rig.joint_map(obj)[j] for j in skeleton.JOINTS]
    world = sampling.sample_fast(obj, obj.animation_data.action, names, list(range(2, 200, 4)))
    glob = world[..., :3, :3] @ world[:1, :, :3, :3].transpose(-1, -2)   # the first sample as reference
    with pytest.raises(DualPoseError, match=r"head is its lowest joint, below the pelvis, in 100% of the frames"):
        binding.check(retarget.to_local(glob.double()), world[..., :3, 3].double())


def test_left_and_right_swapped_in_the_bone_map_are_refused(scene, mocap):
    obj, fps = importer.import_bvh(mocap / "accad_male2_bvh/Male2_B3_Walk.bvh")
    for joint, bone in (("left_hip", "RightUpLeg"), ("right_hip", "LeftUpLeg"), ("left_knee", "RightLeg"),
                        ("right_knee", "LeftLeg"), ("left_ankle", "RightFoot"), ("right_ankle", "LeftFoot"),
                        ("left_foot", "RightToeBase"), ("right_foot", "LeftToeBase")):
        e = obj.dualpose.bone_map.add()
        e.joint, e.bone = joint, bone
    with pytest.raises(DualPoseError, match=r"'Male2_B3_Walk' does not map onto a human skeleton: its canonical "
                                            r"chest is turned 1[5-8]\d degrees from its shoulders"):
        sensors.place(obj, 6)


def test_accad_walk_maps_upright_with_hands_in_line(scene, mocap):
    """ACCAD's zero pose lies along +X with the chest turned 180 degrees: the first frame is the
    reference, the pelvis reads the torso, and the hands follow their forearms at the reference."""
    b, clip = synthesized(mocap / "accad_male2_bvh/Male2_B3_Walk.bvh")
    assert "(rest pose not a T-pose: shoulder axis" in b.reference_pose
    glob = retarget.to_global(clip["rotations"].double())
    up = glob[:, skeleton.INDEX["pelvis"], 2, 2]   # the canonical pelvis's up axis, world z
    assert float(up.mean()) > 0.9
    wrist = rotations_angle(clip["rotations"][:, skeleton.INDEX["left_wrist"]])
    assert float(wrist.mean()) < 20.0   # the body frame's twist bent it 98 degrees across the wrist

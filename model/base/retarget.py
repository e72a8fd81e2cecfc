"""Rig <-> canonical skeleton, in world space from reference-relative rotations.

For canonical joint j played by rig bone b:
  G_j(t) = P_b(t) R_b^T                 the bone's rotation away from its reference, world frame
  Q_j(t) = G_j(t) C_j                   canonical global rotation
  C_j = S_j C_parent(j), C_root = S_0 B
where B turns the canonical body frame (left +X, facing -Y, up +Z) into the rig's body frame
(handles rigs facing +Y), and S_j is the smallest rotation taking the canonical segment, turned
by its parent's C, onto the rig's segment: the canonical T-pose posed bone by bone into the
reference, each twist taken from the parent's (handles T- and A-poses, bone rolls, and a hanging
arm 90 degrees from the T-pose, whose hand must not bend across the wrist). A segment the rig
lacks (a leaf: the hand, the head) keeps its parent's frame. Rest poses are never changed.

The reference (R_b, heads) is the rig's rest when that is a T- or A-pose, else a frame of its
motion (blender/binding.py). The inverse, Q -> P_b, drives a rig from canonical rotations.
"""
import math

import torch

from . import skeleton
from .rotations import rotation_between

J = len(skeleton.JOINTS)


def canonical_directions(dtype=torch.float32):
    """Rest direction of each canonical joint's segment (to its primary child)."""
    offsets = torch.tensor(skeleton.OFFSETS, dtype=dtype)
    dirs = []
    for name in skeleton.JOINTS:
        child = skeleton.SEGMENT_CHILD.get(name)
        if child:
            d = offsets[skeleton.INDEX[child]]
        else:
            d = torch.tensor(skeleton.LEAF_DIRECTIONS[name], dtype=dtype)
        dirs.append(d / d.norm())
    return torch.stack(dirs)


def body_frame(left_hip, right_hip):
    """B: canonical body axes -> the rig's rest body axes (world, Z up)."""
    up = torch.tensor((0.0, 0.0, 1.0), dtype=left_hip.dtype)
    left = left_hip - right_hip
    left = left - (left @ up) * up
    left = left / left.norm()
    forward = torch.linalg.cross(left, up)
    return torch.stack((left, -forward, up), -1)


LIMIT_DEG = 60.0   # a T- or A-pose rest keeps every segment within this of the canonical T-pose
TORSO_DEG = 45.0   # a pelvis segment further than this from the torso is a lumbar joint set aside


def rig_directions(rest_head, mapped, B, canon):
    """[J, 3] unit direction of each joint's segment on the rig (the canonical one, turned by B,
    where the rig has none). The pelvis reads the torso's direction when its own short segment
    departs from it by over TORSO_DEG: ACCAD's lumbar joint sits 7 cm behind the hips, level
    with them, which read as a pelvis turned 90 degrees."""
    def segment(j, c):
        if mapped[j] and mapped[c]:
            d = rest_head[c] - rest_head[j]
            if d.norm() > 1e-6:
                return d / d.norm()
        return None

    dirs = []
    for j, name in enumerate(skeleton.JOINTS):
        child = skeleton.SEGMENT_CHILD.get(name)
        d = segment(j, skeleton.INDEX[child]) if child else None
        dirs.append(d if d is not None else B @ canon[j])
    pelvis, torso = skeleton.INDEX["pelvis"], segment(0, skeleton.INDEX["neck"])
    if torso is not None and float(dirs[pelvis] @ torso) < math.cos(math.radians(TORSO_DEG)):
        dirs[pelvis] = torso
    return torch.stack(dirs)


def departures(rest_head, mapped):
    """{what: degrees} the rest pose departs from the canonical T-pose, in the rig's body frame:
    each mapped segment's direction, and the shoulders' left-right axis against the hips' (a rest
    twisted about the spine). ACCAD's zero pose lies along +X with the chest turned 180 degrees."""
    B = body_frame(rest_head[skeleton.INDEX["left_hip"]], rest_head[skeleton.INDEX["right_hip"]])
    canon = canonical_directions(rest_head.dtype)
    dirs = rig_directions(rest_head, mapped, B, canon)
    out = {name: _degrees(dirs[j], B @ canon[j]) for j, name in enumerate(skeleton.JOINTS)
           if mapped[j] and skeleton.SEGMENT_CHILD.get(name)}
    for left, right in (("left_shoulder", "right_shoulder"), ("left_collar", "right_collar")):
        li, ri = skeleton.INDEX[left], skeleton.INDEX[right]
        if mapped[li] and mapped[ri] and (rest_head[li] - rest_head[ri]).norm() > 1e-6:
            out["shoulder axis"] = _degrees(rest_head[li] - rest_head[ri], B[:, 0])
            break
    return out


def _degrees(u, v):
    cos = float(u @ v) / max(float(u.norm() * v.norm()), 1e-12)
    return float(torch.tensor(max(-1.0, min(1.0, cos))).acos().rad2deg())


def tpose_like(rest_head, mapped):
    """(ok, worst): whether the rest can be the reference pose, and its worst departure."""
    dep = departures(rest_head, mapped)
    worst = max(dep.items(), key=lambda kv: kv[1]) if dep else ("", 0.0)
    return worst[1] <= LIMIT_DEG, worst


IMPLAUSIBLE_DEG = 60.0   # a mapped frame this far, on average, from the rig's own joints is wrong


def implausible(local, joints, mapped):
    """Why the canonical pose of a clip cannot be a person's (None when it can), from its local
    rotations [T, J, 3, 3] and the rig's joint positions [T, J, 3]: the head lowest of all, under
    the pelvis, through most of the clip (upside down; a handstand stands on the hands), or the
    canonical pelvis or chest turned away from the rig's own hips, spine or shoulders (a wrong
    bone map, left and right swapped, a rest misread)."""
    glob = to_global(local.double())
    joints = joints.double()
    i = skeleton.INDEX
    head = joints[:, i["head"], 2]
    lowest = (head <= joints[:, [j for j in range(J) if mapped[j]], 2].amin(-1) + 1e-6) & (head < joints[:, 0, 2] - 0.1)
    share = float(lowest.double().mean())
    if mapped[i["head"]] and share > 0.9:
        return f"its head is its lowest joint, below the pelvis, in {share:.0%} of the frames"
    up = torch.tensor((0.0, 0.0, 1.0), dtype=joints.dtype)
    torso = joints[:, i["neck"]] - joints[:, i["pelvis"]]
    upright = torch.nn.functional.cosine_similarity(torso, up.expand_as(torso), dim=-1) > math.cos(math.radians(30))
    checks = (("pelvis", 0, joints[:, i["left_hip"]] - joints[:, i["right_hip"]], None, "hips", IMPLAUSIBLE_DEG),
              ("pelvis", 2, torso, upright, "upright spine", 80.0),   # sitting tilts the pelvis back 60-70
              ("chest", 0, joints[:, i["left_shoulder"]] - joints[:, i["right_shoulder"]], None, "shoulders",
               IMPLAUSIBLE_DEG))
    for what, axis, ref, frames, against, limit in checks:
        if frames is not None and int(frames.sum()) < 10:
            continue   # a clip without an upright spine (lying throughout) has nothing to compare
        joint = i["spine3" if what == "chest" else what]
        cos = torch.nn.functional.cosine_similarity(glob[:, joint, :, axis], ref, dim=-1)
        deg = cos.clamp(-1, 1).acos().rad2deg()
        deg = float(deg[frames].mean() if frames is not None else deg.mean())
        if deg > limit:
            return f"its canonical {what} is turned {deg:.0f} degrees from its {against}"
    return None


class Retarget:
    """Maps one rig's mapped bones to and from the canonical skeleton.

    rest_rot [J, 3, 3]: world rest rotation of the bone playing each joint
    (rows for unmapped optional joints are ignored), rest_head [J, 3]: world
    rest head positions, mapped [J] bools.
    """

    def __init__(self, rest_rot, rest_head, mapped):
        self.mapped = list(mapped)
        self.rest_rot = rest_rot
        self.B = body_frame(rest_head[skeleton.INDEX["left_hip"]], rest_head[skeleton.INDEX["right_hip"]])
        canon = canonical_directions(rest_rot.dtype)
        rig_dirs = rig_directions(rest_head, self.mapped, self.B, canon)
        frames = []
        for j in range(J):   # each segment's smallest turn, from its parent's frame: parents first
            frame = self.B if skeleton.PARENTS[j] < 0 else frames[skeleton.PARENTS[j]]
            child = skeleton.SEGMENT_CHILD.get(skeleton.JOINTS[j])
            has_segment = self.mapped[j] and child is not None and self.mapped[skeleton.INDEX[child]]
            frames.append(rotation_between(frame @ canon[j], rig_dirs[j]) @ frame if has_segment else frame)
        self.C = torch.stack(frames)   # reference-to-canonical per joint

    def global_rotations(self, pose_rot):
        """pose_rot [T, J, 3, 3] world rotations of mapped bones -> canonical Q [T, J, 3, 3]."""
        q = pose_rot @ self.rest_rot.transpose(-1, -2) @ self.C
        out = []
        for j in range(J):
            if self.mapped[j]:
                out.append(q[:, j])
            else:   # an unmapped optional joint follows its parent
                out.append(out[skeleton.PARENTS[j]])
        return torch.stack(out, 1)

    def bone_rotations(self, glob):
        """Inverse: canonical global Q [..., J, 3, 3] -> world rotations of the mapped bones."""
        return glob @ self.C.transpose(-1, -2).to(glob.dtype) @ self.rest_rot.to(glob.dtype)


def to_local(glob):
    """Global [..., J, 3, 3] -> local (joint 0 stays global)."""
    out = [glob[..., 0, :, :]]
    for j in range(1, J):
        out.append(glob[..., skeleton.PARENTS[j], :, :].transpose(-1, -2) @ glob[..., j, :, :])
    return torch.stack(out, -3)


def to_global(local):
    out = [local[..., 0, :, :]]
    for j in range(1, J):
        out.append(out[skeleton.PARENTS[j]] @ local[..., j, :, :])
    return torch.stack(out, -3)

"""Rig <-> canonical skeleton, in world space from rest-relative rotations.

For canonical joint j played by rig bone b:
  G_j(t) = P_b(t) R_b^T                 the bone's rotation away from its rest, world frame
  Q_j(t) = G_j(t) B A_j                 canonical global rotation
where B turns the canonical body frame (left +X, facing -Y, up +Z) into the
rig's rest body frame (handles rigs facing +Y), and A_j is the smallest
rotation taking the canonical rest segment onto the rig's rest segment
(handles T-pose vs A-pose and bone rolls). Rest poses are never changed.
The inverse, Q -> P_b, drives a rig from canonical rotations.
"""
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


class Retarget:
    """Maps one rig's mapped bones to and from the canonical skeleton.

    rest_rot [J, 3, 3]: world rest rotation of the bone playing each joint
    (rows for unmapped optional joints are ignored), rest_head [J, 3]: world
    rest head positions, mapped [J] bools.
    """

    def __init__(self, rest_rot, rest_head, mapped):
        self.mapped = list(mapped)
        self.rest_rot = rest_rot
        dtype = rest_rot.dtype
        self.B = body_frame(rest_head[skeleton.INDEX["left_hip"]], rest_head[skeleton.INDEX["right_hip"]])
        canon = canonical_directions(dtype)
        rig_dirs = self._rig_directions(rest_head, canon)
        self.A = rotation_between(canon, rig_dirs @ self.B)   # both in the canonical body frame
        self.C = self.B @ self.A                               # rest-to-canonical per joint

    def _rig_directions(self, rest_head, canon):
        dirs = []
        for j, name in enumerate(skeleton.JOINTS):
            child = skeleton.SEGMENT_CHILD.get(name)
            c = skeleton.INDEX[child] if child else None
            if self.mapped[j] and c is not None and self.mapped[c]:
                d = rest_head[c] - rest_head[j]
                if d.norm() > 1e-6:
                    dirs.append(d / d.norm())
                    continue
            dirs.append(self.B @ canon[j])  # no rig segment: take the canonical one
        return torch.stack(dirs)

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

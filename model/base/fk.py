"""Batched forward kinematics in torch.

Two forms: Blender's armature evaluation (rest matrices + per-frame basis
matrices, the fast synthesis path), and the canonical skeleton's FK from local
rotations (training loss, ground truth).
"""
import torch

from . import skeleton


def armature_pose(rest, parents, rot, loc, scale, world=None):
    """Blender's pose transforms, as rotation-scale [T, B, 3, 3] and translation [T, B, 3].

    rest [B, 4, 4] bone rest matrices (armature space, `bone.matrix_local`),
    parents: parent index per bone, -1 for roots, parents before children,
    rot [T, B, 3, 3], loc [T, B, 3], scale [T, B, 3] (or None: all ones): the per-frame channels,
    world [4, 4]: the object's matrix, folded into the roots (then the result is world space).
    pose_b = pose_parent @ rest_parent^-1 @ rest_b @ basis_b, in 3x3 + 3 parts (less work than 4x4).
    """
    inv = torch.linalg.inv(rest)
    top = rest if world is None else world @ rest
    rel = torch.stack([top[b] if par < 0 else inv[par] @ rest[b] for b, par in enumerate(parents)]).to(rot.dtype)
    rel_r, rel_t = rel[:, :3, :3], rel[:, :3, 3]
    basis_r = rot if scale is None else rot * scale.unsqueeze(-2)
    local_r = rel_r @ basis_r                                       # every bone in one batched call
    local_t = (rel_r @ loc.unsqueeze(-1)).squeeze(-1) + rel_t
    out_r, out_t = [None] * len(parents), [None] * len(parents)
    for b, par in enumerate(parents):
        r, t = local_r[:, b], local_t[:, b]
        if par >= 0:
            t = (out_r[par] @ t.unsqueeze(-1)).squeeze(-1) + out_t[par]
            r = out_r[par] @ r
        out_r[b], out_t[b] = r, t
    return torch.stack(out_r, 1), torch.stack(out_t, 1)


def to_matrix(r, t):
    """4x4 matrices from rotation-scale [..., 3, 3] and translation [..., 3]."""
    m = torch.zeros(r.shape[:-2] + (4, 4), dtype=r.dtype)
    m[..., :3, :3] = r
    m[..., :3, 3] = t
    m[..., 3, 3] = 1
    return m


def canonical_offsets(dtype=torch.float32):
    return torch.tensor(skeleton.OFFSETS, dtype=dtype)


def canonical_fk(local, root=None, offsets=None):
    """Joint positions and global rotations of the canonical skeleton.

    local [..., J, 3, 3] local rotations (joint 0: the root's global rotation),
    root [..., 3] pelvis position or None (origin), offsets [J, 3] rest offsets.
    Returns positions [..., J, 3] and global rotations [..., J, 3, 3].
    """
    offsets = canonical_offsets(local.dtype) if offsets is None else offsets
    glob = [local[..., 0, :, :]]
    pos = [torch.zeros(local.shape[:-3] + (3,), dtype=local.dtype) if root is None else root]
    for j in range(1, len(skeleton.PARENTS)):
        par = skeleton.PARENTS[j]
        pos.append(pos[par] + (glob[par] @ offsets[j].unsqueeze(-1)).squeeze(-1))
        glob.append(glob[par] @ local[..., j, :, :])
    return torch.stack(pos, -2), torch.stack(glob, -3)


def joint_positions(local, joints, offsets=None):
    """canonical_fk's positions [..., len(joints), 3] (root at the origin) of the listed joints
    only: FK along their chains (a live tick needs the four foot points, not all 24 joints)."""
    offsets = canonical_offsets(local.dtype) if offsets is None else offsets
    need = set()
    for j in joints:
        while j >= 0 and j not in need:
            need.add(j)
            j = skeleton.PARENTS[j]
    glob, pos = {}, {}
    for j in sorted(need):   # parents have lower indices
        par = skeleton.PARENTS[j]
        if par < 0:
            glob[j], pos[j] = local[..., j, :, :], torch.zeros(local.shape[:-3] + (3,), dtype=local.dtype)
        else:
            pos[j] = pos[par] + (glob[par] @ offsets[j].unsqueeze(-1)).squeeze(-1)
            glob[j] = glob[par] @ local[..., j, :, :]
    return torch.stack([pos[j] for j in joints], -2)

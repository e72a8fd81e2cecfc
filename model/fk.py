"""Batched forward kinematics in torch.

Two forms: Blender's armature evaluation (rest matrices + per-frame basis
matrices, the fast synthesis path), and the canonical skeleton's FK from local
rotations (training loss, ground truth).
"""
import torch

from . import skeleton


def compose_basis(loc, rot, scale):
    """4x4 basis matrices from location [.., 3], rotation matrix [.., 3, 3], scale [.., 3]."""
    m = torch.zeros(loc.shape[:-1] + (4, 4), dtype=loc.dtype)
    m[..., :3, :3] = rot * scale[..., None, :]
    m[..., :3, 3] = loc
    m[..., 3, 3] = 1
    return m


def armature_pose(rest, parents, basis, world=None):
    """Blender's pose matrices in armature space.

    rest [B, 4, 4] bone rest matrices (armature space, `bone.matrix_local`),
    parents: parent index per bone, -1 for roots, parents before children,
    basis [T, B, 4, 4] per-frame local transforms (loc/rot/scale channels),
    world [4, 4]: the object's matrix, folded into the roots (then the result is world space).
    pose_b = pose_parent @ rest_parent^-1 @ rest_b @ basis_b
    """
    inv = torch.linalg.inv(rest)
    top = rest if world is None else world @ rest
    rel = torch.stack([top[b] if par < 0 else inv[par] @ rest[b] for b, par in enumerate(parents)])
    local = rel @ basis
    # Bones of equal depth have their parents already done: one matmul per depth level.
    depth = []
    for par in parents:
        depth.append(0 if par < 0 else depth[par] + 1)
    out = local.clone()
    for level in range(1, max(depth) + 1):
        idx = [b for b, d in enumerate(depth) if d == level]
        out[:, idx] = out[:, [parents[b] for b in idx]] @ local[:, idx]
    return out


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

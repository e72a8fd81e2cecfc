"""Canonical pose -> a rig's pose-bone channels (the inverse of sampling).

Given armature-space target rotations for the bones that play canonical
joints, solve each bone's basis (local channel) rotation parent-first:
  pose_b = pose_p @ rel_b @ basis_b   =>   basis_b = rel_b^T pose_p^T pose_b
Bones without a target (twist helpers, LHipJoint...) keep an identity basis
and simply follow their parent. Rest poses are never touched.
"""
import torch


def relative_rest(rest, parents):
    """rel_b = rest_p^-1 rest_b, [B, 4, 4]."""
    rel = rest.clone()
    for b, p in enumerate(parents):
        if p >= 0:
            rel[b] = torch.linalg.inv(rest[p]) @ rest[b]
    return rel


def basis_rotations(rest, parents, targets):
    """rest [B, 4, 4], parents (parents first), targets {bone index: [T, 3, 3]} armature space.

    Returns basis rotations [T, B, 3, 3].
    """
    t = next(iter(targets.values())).shape[0]
    rel = relative_rest(rest, parents)[:, :3, :3].to(next(iter(targets.values())).dtype)
    eye = torch.eye(3, dtype=rel.dtype).expand(t, 3, 3)
    pose, basis = [None] * len(parents), [None] * len(parents)
    for b, p in enumerate(parents):
        parent_pose = pose[p] if p >= 0 else eye
        if b in targets:
            pose[b] = targets[b]
            basis[b] = rel[b].T @ parent_pose.transpose(-1, -2) @ targets[b]
        else:
            pose[b] = parent_pose @ rel[b]
            basis[b] = eye
    return torch.stack(basis, 1)

"""Bone world transforms over an action, two ways.

`sample_blender` steps the scene (depsgraph): constraints, drivers and NLA
count; it is the reference. `sample_fast` reads the F-curves once and runs
torch FK; it is the fast path for plain animated rigs.
"""
import torch

from ...model.base import fk
from . import rig


def sample_blender(obj, names, frames, progress=None):
    """World matrices [T, len(names), 4, 4] (metres) by frame_set."""
    scene = obj.users_scene[0] if obj.users_scene else None
    if scene is None:
        raise ValueError(f"'{obj.name}' is in no scene")
    current = scene.frame_current
    out = torch.empty(len(frames), len(names), 4, 4, dtype=torch.float64)
    pbs = [obj.pose.bones[n] for n in names]
    try:
        for t, f in enumerate(frames):
            scene.frame_set(f)
            world = rig.world_matrix(obj)
            out[t] = world @ torch.stack([rig.to_tensor(pb.matrix) for pb in pbs])
            if progress:
                progress.update(t + 1)
    finally:
        scene.frame_set(current)
    return out


def sample_fast(obj, action, names, frames):
    """World matrices [T, len(names), 4, 4] (metres) by batched torch FK."""
    order = rig.chain_closure(obj, names)
    rest, parents = rig.rest_matrices(obj, order)
    rot, loc, scale = rig.basis_channels(obj, action, frames, order)
    r, t = fk.armature_pose(rest.to(rot.dtype), parents, rot, loc, scale, rig.world_matrix(obj).to(rot.dtype))
    idx = [order.index(n) for n in names]
    return fk.to_matrix(r[:, idx], t[:, idx])

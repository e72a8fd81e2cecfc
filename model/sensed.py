"""Make the output agree with what the sensors measure.

After calibration every sensed segment's global orientation is known: a virtual sensor's
frame is its segment's canonical frame (synthesis places it so, and calibration maps a real
sensor onto it). The network's output has those segments off by 10-30 degrees, so this
deterministic post-step sets them: the sensed joint's local rotation is re-solved against
its (possibly corrected) parent, and every other joint keeps its predicted local rotation,
so hands follow their forearm. Future frames get the same local correction ("carry").
"""

import torch

from . import skeleton
from .config import SENSED_MODES
from .rotations import axis_angle_from_matrix, matrix_from_axis_angle, matrix_from_sixd, sixd_from_matrix

MODES = SENSED_MODES
DECAY_FRAMES = 10.0   # "decay": the correction fades as exp(-t / DECAY_FRAMES) over the forecast


def sensed_joints(sites):
    """Canonical joint index of each site's segment."""
    return [skeleton.INDEX[skeleton.SITE_SEGMENT[s]] for s in sites]


def _ancestors(joints):
    """Every joint above a sensed one, in index order (parents come first)."""
    need = set()
    for j in joints:
        p = skeleton.PARENTS[j]
        while p >= 0:
            need.add(p)
            p = skeleton.PARENTS[p]
    return sorted(need | set(joints))


def _fix_current(cur, measured, joints):
    """cur [B, J, 3, 3] locals -> the sensed joints' new locals [B, N, 3, 3]: each measured
    global re-solved against its parent's global, corrected ancestors included."""
    by_joint = {j: k for k, j in enumerate(joints)}
    glob, fixed = {}, [None] * len(joints)
    for j in _ancestors(joints):
        parent = skeleton.PARENTS[j]
        if j in by_joint:
            g = measured[:, by_joint[j]].to(cur.dtype)
            fixed[by_joint[j]] = g if parent < 0 else glob[parent].transpose(-1, -2) @ g
        else:
            g = cur[:, j] if parent < 0 else glob[parent] @ cur[:, j]
        glob[j] = g
    return torch.stack(fixed, 1)


def _carry(fixed, cur, future, decay):
    """The current frame's local corrections applied to the sensed joints' future locals
    [B, T, N, 3, 3]; with ``decay``, a fraction exp(-t / decay) of each correction's angle."""
    delta = fixed @ cur.transpose(-1, -2)                               # [B, N, 3, 3]
    if not decay:
        return delta[:, None] @ future
    t = torch.arange(1, future.shape[1] + 1, dtype=future.dtype)
    w = torch.exp(-t / decay)[None, :, None, None]
    return matrix_from_axis_angle(axis_angle_from_matrix(delta)[:, None] * w) @ future


def impose(local, measured, joints, carry=True, decay=None):
    """local [B, T, J, 3, 3] (joint 0 global), measured [B, N, 3, 3] world rotations of the
    sensed segments at frame 0, joints [N] their indices -> corrected local rotations."""
    out = local.clone()
    fixed = _fix_current(local[:, 0], measured, joints)
    out[:, 0, joints] = fixed
    if carry and local.shape[1] > 1:
        out[:, 1:, joints] = _carry(fixed, local[:, 0, joints], local[:, 1:, joints], decay)
    return out


def impose_sixd(out6, window, sites, mode="carry"):
    """The same on a PoseModel output [B, T, J, 6], measurements from the raw window
    [B, S, N, 15] (its last frame). Only the sensed joints' outputs change."""
    if mode == "off":
        return out6
    from .dataset import ROT
    b, _, n, _ = window.shape
    joints = sensed_joints(sites)
    measured = window[:, -1, :, ROT].reshape(b, n, 3, 3)
    cur = matrix_from_sixd(out6[:, 0])
    fixed = _fix_current(cur, measured, joints)
    out = out6.clone()
    out[:, 0, joints] = sixd_from_matrix(fixed).to(out6.dtype)
    if mode in ("carry", "decay") and out6.shape[1] > 1:
        future = matrix_from_sixd(out6[:, 1:, joints])
        moved = _carry(fixed, cur[:, joints], future, DECAY_FRAMES if mode == "decay" else None)
        out[:, 1:, joints] = sixd_from_matrix(moved).to(out6.dtype)
    return out

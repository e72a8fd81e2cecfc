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
from .rotations import axis_angle_from_matrix, matrix_from_axis_angle, matrix_from_sixd, sixd_from_matrix

MODES = ("off", "current", "carry", "decay")
DECAY_FRAMES = 10.0   # "decay": the correction fades as exp(-t / DECAY_FRAMES) over the forecast


def sensed_joints(sites):
    """Canonical joint index of each site's segment."""
    return [skeleton.INDEX[skeleton.SITE_SEGMENT[s]] for s in sites]


def impose(local, measured, joints, carry=True, decay=None):
    """local [B, T, J, 3, 3] (joint 0 global), measured [B, N, 3, 3] world rotations of the
    sensed segments at frame 0, joints [N] their indices -> corrected local rotations."""
    by_joint = dict(zip(joints, range(len(joints)), strict=True))
    cur = local[:, 0]
    glob, fixed = [], cur.clone()
    for j in range(cur.shape[1]):
        parent = skeleton.PARENTS[j]
        if j in by_joint:
            g = measured[:, by_joint[j]].to(cur.dtype)
            fixed[:, j] = g if parent < 0 else glob[parent].transpose(-1, -2) @ g
        else:
            g = cur[:, j] if parent < 0 else glob[parent] @ cur[:, j]
        glob.append(g)
    out = local.clone()
    out[:, 0] = fixed
    if carry and local.shape[1] > 1:
        idx = list(by_joint)
        delta = fixed[:, idx] @ cur[:, idx].transpose(-1, -2)          # [B, N, 3, 3]
        delta = delta[:, None].expand(-1, local.shape[1] - 1, -1, -1, -1)
        if decay:   # a fraction exp(-t / decay) of the correction's angle at forecast frame t
            t = torch.arange(1, local.shape[1], dtype=local.dtype)
            w = torch.exp(-t / decay)[None, :, None, None]
            delta = matrix_from_axis_angle(axis_angle_from_matrix(delta) * w)
        out[:, 1:, idx] = delta @ local[:, 1:, idx]
    return out


def impose_sixd(out6, window, sites, mode="carry"):
    """The same on a PoseModel output [B, T, J, 6], measurements from the raw window
    [B, S, N, 15] (its last frame)."""
    if mode == "off":
        return out6
    from .dataset import ROT
    b, _, n, _ = window.shape
    measured = window[:, -1, :, ROT].reshape(b, n, 3, 3)
    local = impose(matrix_from_sixd(out6), measured, sensed_joints(sites), carry=mode in ("carry", "decay"),
                   decay=DECAY_FRAMES if mode == "decay" else None)
    return sixd_from_matrix(local).to(out6.dtype)

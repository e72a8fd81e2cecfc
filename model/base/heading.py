"""The pelvis heading frame: the yaw-only rotation the network's inputs are turned into, and
the windows turned into it (data.Windows, the network's normalisation, root motion)."""
import torch

from .dataset import ACC, ROT


def heading(rot):
    """Yaw-only rotation H [..., 3, 3] of a pelvis sensor: its canonical left axis, flattened."""
    left = rot[..., :, 0]
    x, y = left[..., 0], left[..., 1]
    n = torch.sqrt(x * x + y * y).clamp(min=1e-6)
    c, s = x / n, y / n
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack((c, -s, zero, s, c, zero, zero, zero, one), -1).reshape(c.shape + (3, 3))


def to_heading_frame(x, pelvis):
    """Rotate a window [B, S, N, 15] into the heading of its last frame's pelvis sensor.

    Rotations and world accelerations turn by H^T; angular velocity is in the
    sensor frame and stays. Returns (window, H [B, 3, 3]).
    """
    b, s, n, _ = x.shape
    h = heading(x[:, -1, pelvis, ROT].reshape(b, 3, 3))
    ht = h.transpose(-1, -2)[:, None, None]
    rot = ht @ x[..., ROT].reshape(b, s, n, 3, 3)
    acc = (ht @ x[..., ACC].unsqueeze(-1)).squeeze(-1)
    return torch.cat((rot.reshape(b, s, n, 9), acc, x[..., 12:]), -1), h


def to_root_frame(x, pelvis):
    """Root-relative inputs, as TransPose and PIP use them: every other sensor's orientation
    and acceleration in the pelvis sensor's frame of the same frame, the pelvis itself in the
    heading frame (to_heading_frame). Returns (window, H [B, 3, 3])."""
    x, h = to_heading_frame(x, pelvis)
    b, s, n, _ = x.shape
    rot = x[..., ROT].reshape(b, s, n, 3, 3)
    acc = x[..., ACC]
    pt = rot[:, :, pelvis].transpose(-1, -2)[:, :, None]             # [B, S, 1, 3, 3]
    rel_rot, rel_acc = pt @ rot, (pt @ acc.unsqueeze(-1)).squeeze(-1)
    keep = torch.zeros(n, dtype=torch.bool)
    keep[pelvis] = True
    rot = torch.where(keep[:, None, None], rot, rel_rot)
    acc = torch.where(keep[:, None], acc, rel_acc)
    return torch.cat((rot.reshape(b, s, n, 9), acc, x[..., 12:]), -1), h

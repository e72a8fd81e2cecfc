"""The knee is a hinge: an output step that re-solves the thigh above each sensed shank.

In the training clips the true knee turns about the canonical x axis (the leg's lateral
axis) to within 0.9 degrees (median; p90 1.6). The network predicts thigh and shank apart,
and with the shank set to what its sensor measures (model/output/sensed.py) the predicted thigh
leaves the knee bent sideways or twisted. This step keeps each shank's global rotation and
turns the thigh so that the knee's local rotation is the nearest rotation about x: the
knee, ankle and foot then sit where a real leg can put them.
"""
import torch

from ..base import skeleton
from ..base.rotations import matrix_from_sixd, sixd_from_matrix

KNEES = tuple((skeleton.INDEX[f"{side}_hip"], skeleton.INDEX[f"{side}_knee"]) for side in ("left", "right"))


def about_x(m):
    """The rotation about x nearest to m [..., 3, 3] (Frobenius): the angle that best fits
    its y-z block."""
    angle = torch.atan2(m[..., 2, 1] - m[..., 1, 2], m[..., 1, 1] + m[..., 2, 2])
    c, s = angle.cos(), angle.sin()
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack((one, zero, zero, zero, c, -s, zero, s, c), -1).reshape(m.shape)


def _hinge(hip, knee):
    """(thigh, knee) locals -> the thigh turned so the knee is the nearest rotation about x, the
    shank's global rotation unchanged (the thigh takes the difference)."""
    h = about_x(knee)
    return hip @ knee @ h.transpose(-1, -2), h


def knees(local):
    """Local rotations [..., J, 3, 3] with each knee a hinge and each shank's global rotation
    unchanged (the thigh takes the difference)."""
    out = local.clone()
    for hip, knee in KNEES:
        out[..., hip, :, :], out[..., knee, :, :] = _hinge(local[..., hip, :, :], local[..., knee, :, :])
    return out


_LEGS = [hip for hip, _ in KNEES] + [knee for _, knee in KNEES]


def knees_sixd(x):
    """``knees`` on 6D rotations [..., J, 6]; only the hips' and knees' values change."""
    legs = matrix_from_sixd(x[..., _LEGS, :])                  # [..., 4, 3, 3]: the hips, then the knees
    out = x.clone()
    out[..., _LEGS, :] = sixd_from_matrix(torch.cat(_hinge(legs[..., :2, :, :], legs[..., 2:, :, :]), -3)).to(x.dtype)
    return out

"""Root-motion labels from mocap (synthesis time) and the fallback contacts of a pose-only model.

Per foot, a contact flag: the foot is on the ground while one of its two points (the
ankle, or the ball of the foot: the canonical foot offset turned by the ankle's rotation) is both
  * slow: its 3D speed (central difference at 60 Hz) is under ``SPEED`` m/s, and
  * low: its height is within ``HEIGHT`` m of the floor under that kind of point: the
    lowest height of the same point (ankle or ball) of either foot within ``FLOOR_WINDOW``
    s either side. So a constant root-height offset (the CC3 exports), a slightly tilted
    capture floor and short flight phases all leave the labels right.
Either point counts so that a heel strike (ankle still, toes coming down) and a
toe-off (ball still, heel rising) are both contact. A stance does not break for less
than ``GAP`` s: mocap marker noise lifts a planted foot's one-frame speed above SPEED
(the CMU walks' labels flickered there), and no gait lifts a foot and sets it down again
that fast (a run's swing takes some 400 ms), so such gaps between two contacts are filled.

The root velocity is the pelvis joint's backward difference (p_t - p_{t-1}) * fps in
the heading frame of frame t: the yaw-only rotation of the canonical pelvis
(``heading.heading``), so a walk forward reads the same whichever way the walker faces.
Integrating it back needs that frame's heading, which the pose gives.
"""
import torch

from ..base import skeleton
from ..base.constants import RATE
from ..base.heading import heading

SPEED = 0.4           # m/s: a planted foot moves less than this (a swinging one 1-5 m/s)
HEIGHT = 0.08         # m above the point's floor level
FLOOR_WINDOW = 1.0    # s: the floor is the lowest foot point within this time either side
MAX_FOOT = 0.3        # m: farther than this from its ankle, a "ball" is not a foot point
GAP = 0.07            # s: a shorter break between two contacts is filled (4 frames at 60 Hz)

FEET = (("left_ankle", "left_foot"), ("right_ankle", "right_foot"))


def foot_points(joints, mapped=None, glob=None):
    """[T, 2, 2, 3] world points per foot: the ankle and the ball.

    glob [T, 22, 3, 3] canonical global rotations: the ball is then the canonical foot
    offset turned by the ankle's rotation (the same point on every rig, toes or none).
    Without it, the rig's toe joint where it is mapped, else the ankle twice.
    """
    feet = []
    for ankle, ball in FEET:
        a, b = skeleton.INDEX[ankle], skeleton.INDEX[ball]
        if glob is not None:
            off = torch.tensor(skeleton.OFFSETS[b], dtype=joints.dtype)
            feet.append(torch.stack((joints[:, a], joints[:, a] + glob[:, a].to(joints.dtype) @ off), 1))
            continue
        # An unmapped toe may sit anywhere (synthesis fills it with another bone): the ball
        # counts only where it is mapped and stays within a foot's length of the ankle.
        near = joints.shape[0] and float((joints[:, b] - joints[:, a]).norm(dim=-1).median()) < MAX_FOOT
        if (mapped is None or mapped[b]) and near:
            feet.append(joints[:, [a, b]])
        else:
            feet.append(joints[:, [a, a]])
    return torch.stack(feet, 1)


def speed(p, fps):
    """|dp/dt| [T, ...] by central differences (one-sided at the ends) of p [T, ..., 3]."""
    v = torch.zeros_like(p)
    if p.shape[0] >= 2:
        v[1:-1] = (p[2:] - p[:-2]) * (fps / 2)
        v[0] = (p[1] - p[0]) * fps
        v[-1] = (p[-1] - p[-2]) * fps
    return v.norm(dim=-1)


def contact_labels(joints, fps=RATE, mapped=None, glob=None, speed_limit=SPEED, height=HEIGHT):
    """joints [T, 22, 3] world positions (m, Z up) -> contact flags [T, 2] float (left, right).
    glob: canonical global rotations, for the ball of the foot (see ``foot_points``)."""
    pts = foot_points(joints.to(torch.float64), mapped, glob)   # [T, 2, 2, 3]
    z = pts[..., 2]
    floor = local_floor(z.amin(1), int(round(FLOOR_WINDOW * fps))).unsqueeze(1)   # [T, 1, 2]
    low = z - floor < height
    slow = speed(pts, fps) < speed_limit
    return fill_gaps((low & slow).any(-1).float(), int(GAP * fps / 2))


def fill_gaps(flags, r):
    """flags [T, P] 0/1: every run of zeros of at most 2r frames between two ones set to one
    (a morphological closing; outside the clip counts as no contact, so ends stay as they are)."""
    if r < 1 or flags.shape[0] == 0:
        return flags
    pool = torch.nn.functional.max_pool1d
    x = torch.nn.functional.pad(flags.T.unsqueeze(0), (r, r))       # [1, P, T + 2r]
    grown = pool(x, 2 * r + 1, stride=1, padding=r)
    closed = -pool(-grown, 2 * r + 1, stride=1, padding=r)
    return closed[0, :, r:-r].T.contiguous()


def local_floor(z, half):
    """[T, P]: per point kind, the lowest height within +-half frames (a floor that may tilt)."""
    if z.shape[0] == 0:
        return z
    zt = (-z).T.unsqueeze(0)                                   # [1, P, T]
    m = torch.nn.functional.max_pool1d(zt, 2 * half + 1, stride=1, padding=half) if z.shape[0] > 1 else zt
    return (-m[0].T)[: z.shape[0]]


def root_velocity(root_pos, root_rot, fps=RATE):
    """Pelvis velocity [T, 3] (m/s) in each frame's heading frame; frame 0 repeats frame 1."""
    p = root_pos.to(torch.float64)
    v = torch.zeros_like(p)
    v[1:] = (p[1:] - p[:-1]) * fps
    if p.shape[0] > 1:
        v[0] = v[1]
    h = heading(root_rot.to(torch.float64))
    return (h.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)


def world_velocity(v_heading, root_rot):
    """The inverse of ``root_velocity``'s rotation: heading-frame [.., 3] -> world."""
    h = heading(root_rot.to(v_heading.dtype))
    return (h @ v_heading.unsqueeze(-1)).squeeze(-1)


# --- fallback for pose-only checkpoints ---
FALLBACK_SOFTNESS = 0.02   # m: the lower foot's contact probability rises over this height gap


def fallback_contacts(rel_feet_z):
    """Contact probabilities [..., 2] from the pose alone: the lower foot is planted.

    rel_feet_z [..., 2] the feet's lowest point heights relative to the pelvis. The
    left foot gets sigmoid(gap / softness), the right its complement, then both are
    divided by the larger: the lower foot is always fully planted (1), and in double
    support (equal heights) both are, so the fusion follows both feet equally.
    """
    gap = rel_feet_z[..., 1] - rel_feet_z[..., 0]   # > 0: the left foot is lower
    left = torch.sigmoid(gap / FALLBACK_SOFTNESS)
    c = torch.stack((left, 1 - left), -1)
    return c / c.amax(-1, keepdim=True)

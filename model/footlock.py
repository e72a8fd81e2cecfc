"""Foot locking (pure torch): a planted foot stays where it landed on the shown pose.

The fused root (model/translation.py) follows the regressed velocity as much as the feet, so a
planted foot of the network's pose would slide; this step bends that leg instead. Per foot,
with the contact weight s = smoothstep of its probability (translation.LOW .. HIGH):

* the ankle's world point when s first rises above 0 is its lock target, kept while s > 0;
* the ankle is moved to A + s (target - A): a two-bone IK on the canonical leg (thigh, shank)
  first sets the knee's flexion for the hip-to-target distance (about the knee's own hinge,
  the plane of thigh and shank), then swings the leg about the hip onto the target;
* the foot keeps its global rotation; every other joint its local one.

So the lock fades in and out with the contact probability and never snaps. ``FootLock`` is
the online form (live, one frame at a time); ``lock_clip`` runs it over a clip (bake, eval).
"""
import torch

from . import skeleton
from .rotations import matrix_from_axis_angle

LEGS = tuple(tuple(skeleton.INDEX[j] for j in (f"{side}_hip", f"{side}_knee", f"{side}_ankle"))
             for side in ("left", "right"))   # thigh, shank, foot joints
_EPS = 1e-6


def _smoothstep(x):
    x = x.clamp(0.0, 1.0)
    return x * x * (3 - 2 * x)


def _turn(a, b):
    """The smallest rotation [3, 3] taking direction a to direction b (both [3])."""
    axis = torch.linalg.cross(a, b)
    sin, cos = axis.norm(), torch.dot(a, b)
    if sin < _EPS:   # parallel (no turn) or opposite (never for a leg within reach)
        return torch.eye(3, dtype=a.dtype)
    return matrix_from_axis_angle(axis / sin * torch.atan2(sin, cos))


def two_bone(hip, thigh, shank, u0, v0, target):
    """Thigh and shank global rotations [3, 3] that put the ankle on ``target`` [3] (or as near as
    the leg reaches), from the current ones; u0, v0: the knee and ankle rest offsets [3]."""
    u, v = thigh @ u0, shank @ v0                       # hip -> knee, knee -> ankle
    l1, l2 = u.norm(), v.norm()
    d = (target - hip).norm().clamp(float(abs(l1 - l2)) + 1e-6, float(l1 + l2) - 1e-6)
    # flexion phi (0: straight) with |u + v| = d
    want = torch.acos(((d * d - l1 * l1 - l2 * l2) / (2 * l1 * l2)).clamp(-1.0, 1.0))
    now = torch.acos((torch.dot(u, v) / (l1 * l2)).clamp(-1.0, 1.0))
    hinge = torch.linalg.cross(u, v)
    hinge = hinge / hinge.norm() if hinge.norm() > _EPS else thigh[:, 0]   # straight: the thigh's x axis
    bend = matrix_from_axis_angle(hinge * (want - now))
    v = bend @ v
    swing = _turn(u + v, target - hip)
    return swing @ thigh, swing @ bend @ shank


class FootLock:
    """Online foot lock. ``step`` returns the shown frame's local rotations with locked legs."""

    def __init__(self, low=0.5, high=0.9):
        self.low, self.high = low, high
        self.offsets = torch.tensor(skeleton.OFFSETS, dtype=torch.float64)
        self.reset()

    def reset(self):
        self.targets = [None, None]

    def step(self, local, root, contact):
        """local [J, 3, 3] (joint 0: the root's global rotation), root [3] the pelvis world
        position, contact [2] probabilities -> local [J, 3, 3] (a new tensor)."""
        local = local.to(torch.float64).clone()
        root = root.to(torch.float64)
        weights = _smoothstep((contact.to(torch.float64) - self.low) / (self.high - self.low))
        pelvis = local[0]
        for i, (h, k, a) in enumerate(LEGS):
            s = float(weights[i])
            thigh = pelvis @ local[h]
            shank = thigh @ local[k]
            foot = shank @ local[a]
            hip = root + pelvis @ self.offsets[h]
            ankle = hip + thigh @ self.offsets[k] + shank @ self.offsets[a]
            if s <= 0.0:
                self.targets[i] = None
                continue
            if self.targets[i] is None:
                self.targets[i] = ankle.clone()
            goal = ankle + s * (self.targets[i] - ankle)
            thigh, shank = two_bone(hip, thigh, shank, self.offsets[k], self.offsets[a], goal)
            local[h] = pelvis.transpose(-1, -2) @ thigh
            local[k] = thigh.transpose(-1, -2) @ shank
            local[a] = shank.transpose(-1, -2) @ foot
        return local


def needed(source):
    """Whether a root-motion source leaves planted feet sliding: the network's heads do (the
    root follows their velocity too); the pose-only fallback pins the planted foot itself."""
    return source != "fallback"


def lock_clip(local, root, contact, source="heads"):
    """FootLock over a clip: local [T, J, 3, 3], root [T, 3], contact [T, 2] -> [T, J, 3, 3]
    (float64; unchanged where ``needed(source)`` is false)."""
    local = local.to(torch.float64)
    if not needed(source) or not local.shape[0]:
        return local.clone()
    lock = FootLock()
    return torch.stack([lock.step(local[t], root[t], contact[t]) for t in range(local.shape[0])])

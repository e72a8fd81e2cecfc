"""Foot locking (pure torch): a planted foot stays where it landed on the shown pose.

The fused root (model/root/translation.py) follows the regressed velocity as much as the feet, so a
planted foot of the network's pose would slide; this step bends that leg instead. Per foot,
with the contact weight s = smoothstep of its probability (translation.LOW .. HIGH, as the
fusion weighs the foot):

* the ankle's world point when s first rises above 0 is its lock target, kept while s > 0;
* the ankle is moved to A + s (target - A): a two-bone IK on the canonical leg (thigh, shank)
  first sets the knee's flexion for the hip-to-target distance (about the knee's own hinge,
  the plane of thigh and shank), then swings the leg about the hip onto the target;
* the foot keeps its global rotation; every other joint its local one.

So the lock fades in and out with the contact probability and never snaps. ``FootLock`` is
the online form (live, one frame at a time); ``fuse_and_lock`` fuses a clip's root path and
locks its feet on it (bake, bake --range, eval).
"""
import math

import torch

from ..base import mat9, skeleton
from ..base.constants import EPS
from . import translation
from .translation import HIGH, LOW, smoothstep

LEGS = torch.tensor([[skeleton.INDEX[f"{side}_{j}"] for side in ("left", "right")]
                     for j in ("hip", "knee", "ankle")])   # [3, 2]: thigh, shank, foot joint per leg


def _apply(m, x):
    return (m @ x.unsqueeze(-1)).squeeze(-1)


def _rotation(axis, angle):
    """Rodrigues: rotations [..., 3, 3] by ``angle`` [...] about unit ``axis`` [..., 3]
    (fewer small ops than the quaternion path: this runs every live tick)."""
    eye = torch.eye(3, dtype=axis.dtype)
    rows = axis.unsqueeze(-2).expand(*axis.shape[:-1], 3, 3)
    skew = torch.linalg.cross(rows, eye.expand_as(rows)).transpose(-1, -2)   # skew @ x = axis x x
    c, s = torch.cos(angle)[..., None, None], torch.sin(angle)[..., None, None]
    return c * eye + s * skew + (1 - c) * axis.unsqueeze(-1) * axis.unsqueeze(-2)


def _turn(a, b):
    """The smallest rotations [..., 3, 3] taking directions a to b [..., 3] (identity where
    they are parallel; never opposite for a leg within reach)."""
    axis = torch.linalg.cross(a, b)
    sin = axis.norm(dim=-1)
    angle = torch.where(sin > EPS, torch.atan2(sin, (a * b).sum(-1)), 0.0)
    return _rotation(axis / sin.clamp(min=EPS).unsqueeze(-1), angle)


def two_bone(hip, thigh, shank, u0, v0, target):
    """Thigh and shank global rotations [..., 3, 3] that put the ankle on ``target`` [..., 3] (or
    as near as the leg reaches), from the current ones; u0, v0 [..., 3]: the knee and ankle
    rest offsets."""
    u, v = _apply(thigh, u0), _apply(shank, v0)          # hip -> knee, knee -> ankle
    l1, l2 = u.norm(dim=-1), v.norm(dim=-1)
    d = torch.minimum(torch.maximum((target - hip).norm(dim=-1), (l1 - l2).abs() + EPS), l1 + l2 - EPS)
    # flexion phi (0: straight) with |u + v| = d, about the knee's hinge (the thigh's x axis when straight)
    want = torch.acos(((d * d - l1 * l1 - l2 * l2) / (2 * l1 * l2)).clamp(-1.0, 1.0))
    now = torch.acos(((u * v).sum(-1) / (l1 * l2)).clamp(-1.0, 1.0))
    hinge = torch.linalg.cross(u, v)
    size = hinge.norm(dim=-1, keepdim=True)
    hinge = torch.where(size > EPS, hinge / size.clamp(min=EPS), thigh[..., :, 0])
    bend = _rotation(hinge, want - now)
    swing = _turn(u + _apply(bend, v), target - hip)
    return swing @ thigh, swing @ bend @ shank


class FootLock:
    """Online foot lock. ``step`` returns the shown frame's local rotations with locked legs."""

    def __init__(self, low=LOW, high=HIGH):
        self.bounds = torch.tensor([low, high], dtype=torch.float64)
        self.offsets = torch.tensor(skeleton.OFFSETS, dtype=torch.float64)
        from ..base.tracing import traced_once
        self.legs = traced_once(lock_legs, _legs_example)   # live and bake run it every frame
        self.reset()

    def reset(self):
        self.planted = torch.zeros(2, dtype=torch.bool)
        self.targets = torch.zeros(2, 3, dtype=torch.float64)

    def step(self, local, root, contact):
        """local [J, 3, 3] (joint 0: the root's global rotation), root [3] the pelvis world
        position, contact [2] probabilities -> local [J, 3, 3] (a new float64 tensor)."""
        d = torch.float64
        local, self.planted, self.targets = self.legs(local.to(d), root.to(d), contact.to(d), self.planted,
                                                      self.targets, self.offsets, self.bounds)
        return local


def lock_legs(local, root, contact, planted, targets, offsets, bounds):
    """FootLock.step (pure, branch-free): local [J, 3, 3] float64, root [3], contact [2], the
    lock's planted [2] and targets [2, 3], the skeleton's offsets, (low, high) bounds -> (local
    with the legs of the feet in contact bent onto their targets, planted now, the targets with
    newly planted feet's ankles taken). With no foot down the pose is returned as it was."""
    s = smoothstep((contact - bounds[0]) / (bounds[1] - bounds[0]))   # [2]
    on = s > 0
    h, k, a = LEGS
    pelvis = local[0]
    thigh = pelvis @ local[h]                                   # both legs at once: [2, 3, 3]
    shank = thigh @ local[k]
    foot = shank @ local[a]
    hip = root + _apply(pelvis, offsets[h])
    ankle = hip + _apply(thigh, offsets[k]) + _apply(shank, offsets[a])
    targets = torch.where((on & ~planted)[:, None], ankle, targets)   # newly planted
    goal = ankle + s[:, None] * (targets - ankle)
    new_thigh, new_shank = two_bone(hip, thigh, shank, offsets[k], offsets[a], goal)
    thigh = torch.where(on[:, None, None], new_thigh, thigh)
    shank = torch.where(on[:, None, None], new_shank, shank)
    locked = local.clone()
    locked[h] = pelvis.transpose(-1, -2) @ thigh
    locked[k] = thigh.transpose(-1, -2) @ shank
    locked[a] = shank.transpose(-1, -2) @ foot
    return torch.where(on.any(), locked, local), on, targets


def _legs_example():
    """lock_legs' arguments on a bent pose with one foot newly planted and one held."""
    from ..base.rotations import matrix_from_axis_angle
    d = torch.float64
    g = torch.Generator().manual_seed(0)
    local = matrix_from_axis_angle(0.3 * torch.randn(len(skeleton.PARENTS), 3, generator=g, dtype=d))
    return (local, torch.tensor([0.1, 0.2, 0.9], dtype=d), torch.tensor([0.7, 1.0], dtype=d),
            torch.tensor([False, True]), torch.zeros(2, 3, dtype=d), torch.tensor(skeleton.OFFSETS, dtype=d),
            torch.tensor([LOW, HIGH], dtype=d))


class LiveRoot:
    """Live root motion with the network's heads: ``step`` = tracker.step on the pose's feet, then
    lock.step on its root (the same values), on Python floats (translation.advance_floats,
    lock_floats): a tick's few 3-vectors cost less as floats than as ~150 torch ops, traced or
    not. The tracker and the lock keep the state (tensors), so a tick on another path (a filled
    gap: the fallback) goes on from it. ``probe``: a stage clock (bench tick) or None."""

    def __init__(self, tracker, lock):
        self.tracker, self.lock = tracker, lock
        self.offsets = [tuple(o) for o in skeleton.OFFSETS]
        self.probe = None

    def step(self, local, contact, velocity, foot, frames=1):
        """-> (pelvis position [3], shown local [J, 3, 3]); the tracker must have its first frame."""
        tr, lock = self.tracker, self.lock
        rows = translation.chain_floats(local)
        feet, legs = translation.feet_floats(rows, self.offsets)
        contact, velocity = contact.tolist(), velocity.tolist()
        scalars = (foot, min(1.0, frames / (translation.TURN * tr.fps)), frames / tr.fps, tr.floor, tr.low,
                   tr.high)
        position, travel = translation.advance_floats(tr.position.tolist(), tr.feet.tolist(), tr.travel.tolist(),
                                                      feet, contact, velocity, rows[0], scalars)
        d = torch.float64
        tr.position = torch.tensor(position, dtype=d)
        tr.feet, tr.travel = torch.tensor(feet, dtype=d), torch.tensor(travel, dtype=d)
        if self.probe is not None:
            self.probe.mark("tracker")
        low, high = lock.bounds.tolist()
        shown, planted, targets = lock_floats(local, rows, legs, position, contact, lock.planted.tolist(),
                                              lock.targets.tolist(), self.offsets, low, high)
        lock.planted, lock.targets = torch.tensor(planted), torch.tensor(targets, dtype=d)
        if self.probe is not None:
            self.probe.mark("foot lock")
        return tr.position.clone(), shown


def _turn_floats(a, b):
    axis = mat9.cross(a, b)
    sin = mat9.dot(axis, axis) ** 0.5
    angle = math.atan2(sin, mat9.dot(a, b)) if sin > EPS else 0.0
    k = max(sin, EPS)
    return mat9.rodrigues((axis[0] / k, axis[1] / k, axis[2] / k), angle)


def _two_bone_floats(hip, thigh, shank, u0, v0, target):
    """two_bone on floats (one leg)."""
    mv, mm = mat9.vec, mat9.mul
    u, v = mv(thigh, u0), mv(shank, v0)
    l1, l2 = mat9.dot(u, u) ** 0.5, mat9.dot(v, v) ** 0.5
    to = (target[0] - hip[0], target[1] - hip[1], target[2] - hip[2])
    d = min(max(mat9.dot(to, to) ** 0.5, abs(l1 - l2) + EPS), l1 + l2 - EPS)
    want = math.acos(min(max((d * d - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0), 1.0))
    now = math.acos(min(max(mat9.dot(u, v) / (l1 * l2), -1.0), 1.0))
    hinge = mat9.cross(u, v)
    size = mat9.dot(hinge, hinge) ** 0.5
    hinge = (hinge[0] / size, hinge[1] / size, hinge[2] / size) if size > EPS else (thigh[0], thigh[3], thigh[6])
    bend = mat9.rodrigues(hinge, want - now)
    bv = mv(bend, v)
    swing = _turn_floats((u[0] + bv[0], u[1] + bv[1], u[2] + bv[2]), to)
    return mm(swing, thigh), mm(mm(swing, bend), shank)


def lock_floats(local, rows, legs, root, contact, planted, targets, offsets, low, high):
    """lock_legs on floats, from translation.feet_floats' legs: (shown local [J, 3, 3] in local's
    dtype, only the locked legs' joints rewritten; planted [2]; targets [2][3])."""
    h, k, a = LEGS.tolist()
    planted_now, new_targets, fixed, joints = [], [], [], []
    pelvis = rows[0]
    for f in range(2):
        x = (contact[f] - low) / (high - low)
        s = translation._smooth(x)
        thigh, shank, foot, hip_rel = legs[f]
        hip = (root[0] + hip_rel[0], root[1] + hip_rel[1], root[2] + hip_rel[2])
        ankle = mat9.add(mat9.add(hip, mat9.vec(thigh, offsets[k[f]])),
                                 mat9.vec(shank, offsets[a[f]]))
        target = list(targets[f])
        if s > 0 and not planted[f]:
            target = list(ankle)
        new_targets.append(target)
        planted_now.append(s > 0)
        if s > 0:
            goal = tuple(ankle[i] + s * (target[i] - ankle[i]) for i in range(3))
            thigh, shank = _two_bone_floats(hip, thigh, shank, offsets[k[f]], offsets[a[f]], goal)
            fixed += [mat9.tmul(pelvis, thigh), mat9.tmul(thigh, shank),
                      mat9.tmul(shank, foot)]
            joints += [h[f], k[f], a[f]]
    if not joints:
        return local, planted_now, new_targets
    shown = local.clone()
    shown[joints] = torch.tensor(fixed, dtype=local.dtype).view(-1, 3, 3)
    return shown, planted_now, new_targets


def needed(source):
    """Whether a root-motion source leaves planted feet sliding: the network's heads do (the
    root follows their velocity too); the pose-only fallback pins the planted foot itself."""
    return source != "fallback"


def fuse_and_lock(local, contact, velocity, source="heads", origin=(0.0, 0.0)):
    """A clip's root path and the pose to show, as live gives them frame by frame: the fused
    pelvis path [T, 3] (translation.fuse, with the source's foot weight) and local [T, J, 3, 3]
    with the planted feet locked on it (float64; unlocked where ``needed(source)`` is false)."""
    path = translation.fuse(local, contact, velocity, origin=origin, foot=translation.foot_weight(source))
    local = local.to(torch.float64)
    if not needed(source) or not local.shape[0]:
        return path, local.clone()
    lock = FootLock()
    return path, torch.stack([lock.step(local[t], path[t], contact[t]) for t in range(local.shape[0])])

"""Root translation: the fusion of foot contact and regressed root velocity (pure torch).

Per frame, from the pose (canonical local rotations, root orientation in the world),
the contact probabilities of the two feet and the root velocity in the heading frame:

* a foot in contact stays put: the root moves by that foot's displacement relative to
  the pelvis, reversed (p_t - p_{t-1} = f_{t-1} - f_t), feet weighted by probability
  (with weight ``FOOT`` against the regressed velocity: 1 pins the foot exactly);
* with no contact the regressed velocity moves it (turned into the world by the
  pose's heading, then halfway (``TURN_SHARE``) by the angle between the planted feet's
  travel and its own over the last ``TURN`` seconds: the regressed speed is right and its
  direction off; the feet's stride is short and each foot's direction off by the leg's
  toe-out, so the two directions are averaged);
* the two blend smoothly: s = smoothstep((max contact - LOW) / (HIGH - LOW));
* height: in contact the lowest foot point stands on the floor; in flight the
  velocity carries it; no foot ever goes below the floor (TransPose's gravity rule).

``RootTracker`` is the online form (live, one frame at a time), ``fuse`` runs it over
a clip (bake range, eval); the shown pose's planted feet are then held by model/root/footlock.py.
``root_outputs`` gives a pose-only model's fallback: contacts from the pose (the lower foot
is planted), zero velocity.
"""
import math

import torch

from ..base import fk, mat9, skeleton
from ..base.constants import EPS, RATE
from . import contacts

LOW, HIGH = 0.5, 0.9   # contact probability where the foot term starts / fully takes over
# The foot term's weight in a fully planted frame's horizontal step (the rest: the velocity).
# 1 pins the contact foot; the network's legs swing less than the truth's (0.73x the stride),
# so pinning them shortens every stride, and the foot lock keeps the shown feet planted
# anyway. Chosen on the validation walks and kicks (docs/benchmarks.md, root translation).
FOOT = 0.25
TURN = 1.0   # s: the window over which the velocity's direction is turned onto the feet's
# How far onto the feet's direction: both directions are estimates, off by similar amounts
# (the regressed velocity's own, each planted foot's by the leg's toe-out), so halfway.
TURN_SHARE = 0.5
_FEET = [skeleton.INDEX[j] for pair in contacts.FEET for j in pair]   # l ankle, l ball, r ankle, r ball


def foot_weight(source):
    """FOOT with the network's velocity; 1 for a pose-only model's fallback, whose velocity is
    zero: there the planted foot is all there is to move the root."""
    return 1.0 if source == "fallback" else FOOT


def feet_relative(local):
    """Foot points [..., 2, 2, 3] relative to the pelvis, in world axes, from local [..., J, 3, 3]."""
    return fk.joint_positions(local, _FEET).reshape(*local.shape[:-3], 2, 2, 3)


def smoothstep(x):
    x = x.clamp(0.0, 1.0)
    return x * x * (3 - 2 * x)


class RootTracker:
    """Online fusion. ``step`` returns the pelvis world position [3] of the frame."""

    def __init__(self, origin=(0.0, 0.0), floor=0.0, fps=RATE, low=LOW, high=HIGH, foot=None):
        self.fps, self.low, self.high = float(fps), low, high
        self.foot = FOOT if foot is None else float(foot)
        from ..base.tracing import traced_once
        self._advance = traced_once(advance, _advance_example)   # live runs it every tick
        self.reset(origin, floor)

    def reset(self, origin=None, floor=None):
        """Start again at ``origin`` (x, y on the floor; default: where it was set last)."""
        if origin is not None:
            self.origin = torch.tensor([float(origin[0]), float(origin[1])], dtype=torch.float64)
        if floor is not None:
            self.floor = float(floor)
        self.position = None
        self.feet = None   # the last step's foot points, relative to the pelvis
        self.travel = torch.zeros(2, 2, dtype=torch.float64)   # running (feet, velocity) horizontal steps

    def step(self, feet, contact, velocity, root_rot, foot=None, frames=1):
        """feet [2, 2, 3] foot points relative to the pelvis (world axes), contact [2] in 0..1,
        velocity [3] m/s in the heading frame of root_rot [3, 3] (the pose's root orientation);
        foot: this step's foot weight (default: the tracker's); frames: how many frames passed
        since the last step (live, after a backlog whose older ticks were not fused)."""
        d = torch.float64
        feet = feet.to(d)
        if self.position is None:
            self.position = torch.cat((self.origin, (self.floor - feet[..., 2].amin()).reshape(1)))
            self.feet = feet
            return self.position.clone()
        self.position, self.travel = self._advance(self.position, self.feet, self.travel, feet, contact.to(d),
                                                   velocity.to(d), root_rot.to(d), self.scalars(foot, frames))
        self.feet = feet
        return self.position.clone()

    def scalars(self, foot=None, frames=1):
        """advance's scalars for a step of ``frames`` frames with foot weight ``foot``."""
        return torch.tensor([self.foot if foot is None else foot, min(1.0, frames / (TURN * self.fps)),
                             frames / self.fps, self.floor, self.low, self.high], dtype=torch.float64)


def advance(position, before, travel, feet, contact, velocity, root_rot, scalars):
    """RootTracker.step after its first frame (pure): (position [3], travel [2, 2]) from the last
    ones, the foot points before and now [2, 2, 3], contact [2], velocity [3] (heading frame),
    root_rot [3, 3] and scalars (foot weight, TURN average's share a, the step's seconds,
    floor, LOW, HIGH). Branch-free, so it runs as one traced graph (tracing.traced)."""
    foot, a, dt, floor, low, high = scalars
    contact = contact.clamp(0.0, 1.0)
    ground = floor - feet[..., 2].amin()                # pelvis height with the lowest foot on the floor
    k = feet[..., 2].argmin(-1, keepdim=True)           # each foot's planted point: its lower one now
    now = feet.gather(1, k[..., None].expand(2, 1, 3))[:, 0]
    was = before.gather(1, k[..., None].expand(2, 1, 3))[:, 0]
    foot_step = ((was - now) * contact[:, None]).sum(0) / contact.sum().clamp(min=EPS)
    vel_step = contacts.world_velocity(velocity, root_rot) * dt
    s = smoothstep((contact.max() - low) / (high - low))
    # the velocity's direction turned TURN_SHARE of the way onto the planted feet's recent travel
    travel = travel * (1 - a) + s * a * torch.stack((foot_step[:2], vel_step[:2]))
    f, v = travel
    known = (f.norm() >= EPS) & (v.norm() >= EPS)
    angle = torch.where(known, TURN_SHARE * torch.atan2(v[0] * f[1] - v[1] * f[0], torch.dot(v, f)), 0.0)
    c, si = torch.cos(angle), torch.sin(angle)
    vel_step = torch.stack((c * vel_step[0] - si * vel_step[1], si * vel_step[0] + c * vel_step[1], vel_step[2]))
    w = foot * s   # the foot term's share of the horizontal step
    p = position + w * foot_step + (1 - w) * vel_step
    z = torch.maximum(s * ground + (1 - s) * p[2], ground)
    return torch.cat((p[:2], z.reshape(1))), travel


def _advance_example():
    """advance's arguments on a frame with one foot planted and travel already under way."""
    d = torch.float64
    g = torch.Generator().manual_seed(0)
    feet = torch.randn(2, 2, 3, generator=g, dtype=d) * 0.2 - torch.tensor([0.0, 0.0, 0.8], dtype=d)
    return (torch.tensor([0.1, 0.2, 0.9], dtype=d), feet + 0.01, torch.randn(2, 2, generator=g, dtype=d) * 0.01,
            feet, torch.tensor([0.95, 0.2], dtype=d), torch.tensor([0.3, 1.1, 0.0], dtype=d),
            torch.eye(3, dtype=d), torch.tensor([FOOT, 1 / RATE, 1 / RATE, 0.0, LOW, HIGH], dtype=d))


def fuse(local, contact, velocity, origin=(0.0, 0.0), floor=0.0, fps=RATE, tracker=None, foot=None):
    """Pelvis world positions [T, 3] over a clip: local [T, J, 3, 3] (root global),
    contact [T, 2] probabilities, velocity [T, 3] heading frame. ``tracker``: go on from it."""
    tracker = tracker or RootTracker(origin, floor, fps, foot=foot)
    feet = feet_relative(local.to(torch.float64))
    out = [tracker.step(feet[t], contact[t], velocity[t], local[t, 0]) for t in range(local.shape[0])]
    return torch.stack(out) if out else torch.zeros(0, 3, dtype=torch.float64)


def fallback(local, feet=None):
    """(contact [..., 2], velocity [..., 3]) for a pose-only model: the lower foot is planted
    (``contacts.fallback_contacts``), velocity zero. ``feet``: feet_relative(local), if known."""
    z = (feet_relative(local.to(torch.float64)) if feet is None else feet)[..., 2].amin(-1)
    c = contacts.fallback_contacts(z)
    return c, torch.zeros(c.shape[:-1] + (3,), dtype=c.dtype)


def root_outputs(model, windows, smoother=None):
    """(local [B, 31, J, 3, 3], contact [B, 31, 2], velocity [B, 31, 3], source) of a model on
    raw windows; source is "heads" (the network's own) or "fallback" (pose-only checkpoint).
    smoother: a smoothing.OutputFilter the poses pass through in order (successive windows of one
    take, as live filters them)."""
    from ..base.rotations import matrix_from_sixd
    if getattr(model, "has_root", False):
        pose, contact, velocity = model.forward_root(windows)
    else:
        pose, contact, velocity = model(windows), None, None
    if smoother is not None:
        pose = torch.stack([smoother(p) for p in pose])
    local = matrix_from_sixd(pose).double()
    if contact is None:
        contact, velocity = fallback(local)
        return local, contact, velocity, "fallback"
    return local, contact.double(), velocity.double(), "heads"


def current_outputs(model, windows, batch=256, zero_phase=False):
    """root_outputs' current frame (index 0) of many successive windows [W, S, N, F] of one take,
    in batches, their poses through the model's output filter as live runs it, or with
    zero_phase through the same filter without its lag (output/zerophase.py; bake --range):
    (local [W, J, 3, 3], contact [W, 2], velocity [W, 3], source)."""
    from ..base.rotations import matrix_from_sixd, sixd_from_matrix
    from ..output import zerophase
    from ..output.smoothing import OutputFilter
    smoother = None if zero_phase else OutputFilter.of(model)
    locs, cons, vels, source = [], [], [], None
    with torch.no_grad():
        for lo in range(0, windows.shape[0], batch):
            local, contact, vel, source = root_outputs(model, windows[lo:lo + batch], smoother)
            locs.append(local[:, 0])
            cons.append(contact[:, 0])
            vels.append(vel[:, 0])
    local = torch.cat(locs)
    if zero_phase:
        local = matrix_from_sixd(zerophase.smooth(sixd_from_matrix(local), getattr(model, "smooth", 1.0),
                                                  getattr(model, "max_step", 0.0)))
    return local, torch.cat(cons), torch.cat(vels), source


CONTACT_WEIGHT, VELOCITY_WEIGHT = 0.01, 0.1   # beside Eq. 25's m^2 (docs/model.md, root translation)


def root_loss(contact_prob, velocity, contact, true_velocity):
    """BCE on contacts + MSE on velocity (m/s)^2, skipping label-less (NaN) windows.
    Returns (weighted total, BCE, velocity MSE)."""
    ok = torch.isfinite(contact).all(-1) & torch.isfinite(true_velocity).all(-1)
    if not bool(ok.any()):
        zero = contact_prob.sum() * 0
        return zero, zero, zero
    bce = torch.nn.functional.binary_cross_entropy(contact_prob[ok].clamp(1e-6, 1 - 1e-6), contact[ok])
    mse = ((velocity[ok] - true_velocity[ok]) ** 2).sum(-1).mean()
    return CONTACT_WEIGHT * bce + VELOCITY_WEIGHT * mse, bce, mse


def mirror_labels(contact, velocity):
    """Left/right mirror (model/training/mirror.py reflects X): feet swap, heading-frame x flips."""
    v = velocity.clone()
    v[..., 0] = -v[..., 0]
    return contact.flip(-1), v


# --- the live tick in plain floats (footlock.LiveRoot): the same maths as feet_relative and
# advance on Python floats, float64 as they are, where a handful of 3-vectors made each torch op
# cost more in dispatch than in arithmetic (docs/live.md, the tick's stages) ---

_CHAIN = (0, 1, 4, 7, 2, 5, 8)   # pelvis, then hip, knee, ankle of each leg: the feet's FK chains


def chain_floats(local):
    """The FK chains' locals of local [J, 3, 3] as {joint: 9-tuple} (one tolist, not 7 indexings)."""
    rows = local[list(_CHAIN)].reshape(len(_CHAIN), 9).tolist()
    return dict(zip(_CHAIN, map(tuple, rows), strict=True))


def feet_floats(rows, offsets):
    """feet_relative on the chain's float rows: ((l ankle, l ball), (r ankle, r ball)) 3-tuples, and
    each leg's (thigh, shank) globals with the hip point, for the foot lock."""
    pelvis = rows[0]
    feet, legs = [], []
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        thigh = mat9.mul(pelvis, rows[hip])
        shank = mat9.mul(thigh, rows[knee])
        hip_p = mat9.vec(pelvis, offsets[hip])
        knee_p = mat9.add(hip_p, mat9.vec(thigh, offsets[knee]))
        ankle_p = mat9.add(knee_p, mat9.vec(shank, offsets[ankle]))
        foot = mat9.mul(shank, rows[ankle])
        ball = mat9.add(ankle_p, mat9.vec(foot, offsets[ankle + 3]))   # the foot joint below the ankle
        feet.append((ankle_p, ball))
        legs.append((thigh, shank, foot, hip_p))
    return feet, legs


def _smooth(x):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x)


def advance_floats(position, before, travel, feet, contact, velocity, root_rot, scalars):
    """``advance`` on floats: position (3), before/feet ((2 points of 3) per foot), travel ((2), (2)),
    contact (2), velocity (3), root_rot a 9-tuple, scalars as advance's -> (position, travel)."""
    foot, a, dt, floor, low, high = scalars
    c = [min(max(x, 0.0), 1.0) for x in contact]
    ground = floor - min(p[2] for pts in feet for p in pts)
    step = [0.0, 0.0, 0.0]
    for f in range(2):
        k = 1 if feet[f][1][2] < feet[f][0][2] else 0   # argmin: the first on a tie
        now, was = feet[f][k], before[f][k]
        for i in range(3):
            step[i] += (was[i] - now[i]) * c[f]
    total = max(c[0] + c[1], EPS)
    step = [x / total for x in step]
    x, y = root_rot[0], root_rot[3]   # heading: the root's left axis, flattened
    n = max((x * x + y * y) ** 0.5, EPS)
    hc, hs = x / n, y / n
    vx, vy, vz = velocity
    vel = (dt * (hc * vx - hs * vy), dt * (hs * vx + hc * vy), dt * vz)
    s = _smooth((max(c) - low) / (high - low))
    keep, share = 1 - a, s * a
    f = (travel[0][0] * keep + share * step[0], travel[0][1] * keep + share * step[1])
    v = (travel[1][0] * keep + share * vel[0], travel[1][1] * keep + share * vel[1])
    known = (f[0] * f[0] + f[1] * f[1]) ** 0.5 >= EPS and (v[0] * v[0] + v[1] * v[1]) ** 0.5 >= EPS
    angle = TURN_SHARE * math.atan2(v[0] * f[1] - v[1] * f[0], v[0] * f[0] + v[1] * f[1]) if known else 0.0
    co, si = math.cos(angle), math.sin(angle)
    vel = (co * vel[0] - si * vel[1], si * vel[0] + co * vel[1], vel[2])
    w = foot * s
    p = [position[i] + w * step[i] + (1 - w) * vel[i] for i in range(3)]
    z = max(s * ground + (1 - s) * p[2], ground)
    return (p[0], p[1], z), (f, v)

"""Make the output agree with what the sensors measure.

After calibration every sensed segment's global orientation is known: a virtual sensor's
frame is its segment's canonical frame (synthesis places it so, and calibration maps a real
sensor onto it). The network's output has those segments off by 10-30 degrees, so this
deterministic post-step sets them: the sensed joint's local rotation is re-solved against
its (possibly corrected) parent, and every other joint keeps its predicted local rotation,
so hands follow their forearm. Future frames get the same local correction ("carry").

With ``spread``, the joints above the head and each forearm take a share of its correction
first (SPREAD): a network that has the forearm wrong mostly has the upper arm wrong the same
way, so putting the whole correction into the elbow bends it where the arm is not.
"""

import math

import torch
import torch.nn.functional as fn

from ..base import mat9, skeleton
from ..base.config import SENSED_MODES
from ..base.constants import FUTURE
from ..base.dataset import ROT
from ..base.rotations import fractions, matrix_from_sixd, sixd_from_matrix

MODES = SENSED_MODES
DECAY_FRAMES = 10.0   # "decay": the correction fades as exp(-t / DECAY_FRAMES) over the forecast
# spread: stages of {sensed joint: ((joint above it, the cumulative share of the sensed joint's
# world-frame correction that turns it), ...)}, parents first; a stage's chains are solved together
# (the arms after the spine they hang from). Chosen on the validation subjects (docs/benchmarks.md).
SPREAD = ({"head": (("spine1", 0.1), ("spine2", 0.2), ("spine3", 0.3), ("neck", 0.65))},
          {"left_elbow": (("left_shoulder", 0.5),), "right_elbow": (("right_shoulder", 0.5),)})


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


def _fix_current(rows, measured, joints):
    """rows: per-joint locals [B, 3, 3] -> the sensed joints' new locals [B, N, 3, 3]: each
    measured global re-solved against its parent's global, corrected ancestors included."""
    known = {j: measured[:, k] for k, j in enumerate(joints)}
    glob = _globals(rows, joints, known)
    return torch.stack([known[j] if skeleton.PARENTS[j] < 0 else glob[skeleton.PARENTS[j]].transpose(-1, -2)
                        @ known[j] for j in joints], 1)


def _globals(rows, joints, known):
    """{j: world rotation} of ``joints`` and their ancestors from per-joint locals (joint 0
    global), taking those in ``known`` as given."""
    glob = {}
    for j in _ancestors(joints):
        p = skeleton.PARENTS[j]
        glob[j] = known[j] if j in known else rows[j] if p < 0 else glob[p] @ rows[j]
    return glob


def _spread(rows, measured, joints):
    """Per-joint locals -> the joints whose locals changed (``rows`` updated, no tensor written in
    place: training backpropagates through it): each SPREAD chain turned by its share of the
    world-frame correction its sensed joint needs, and that joint as measured."""
    known = {}
    by_joint = {j: k for k, j in enumerate(joints)}
    if 0 in by_joint:
        rows[0] = known[0] = measured[:, by_joint[0]]   # a sensed root, as _fix_current sets it
    for stage in SPREAD:
        chains = {skeleton.INDEX[n]: [(skeleton.INDEX[a], share) for a, share in c] for n, c in stage.items()
                  if skeleton.INDEX[n] in by_joint}
        if not chains:
            continue
        ends = sorted(chains)
        glob = _globals(rows, ends, known)
        target = measured[:, [by_joint[j] for j in ends]]
        correction = target @ torch.stack([glob[j] for j in ends], 1).transpose(-1, -2)   # world frame
        shares = torch.tensor([[share for _, share in chains[j]] for j in ends], dtype=target.dtype)
        turns = fractions(correction, shares)   # [B, chains, links, 3, 3]
        for c, j in enumerate(ends):
            turned = {a: turns[:, c, k] @ glob[a] for k, (a, _) in enumerate(chains[j])}
            turned[j] = target[:, c]
            for k in sorted(turned):
                p = skeleton.PARENTS[k]
                rows[k] = turned.get(p, glob[p]).transpose(-1, -2) @ turned[k]
            known.update(turned)
    return sorted(known)


def _correct(cur, measured, joints, spread):
    """cur [B, J, 3, 3] -> (corrected locals [B, J, 3, 3], the joints whose local changed)."""
    measured = measured.to(cur.dtype)
    rows = list(cur.unbind(1))
    changed = _spread(rows, measured, joints) if spread else []
    rest = [j for j in joints if j not in changed]   # not yet as measured
    if rest:
        fixed = _fix_current(rows, measured[:, [joints.index(j) for j in rest]], rest)
        for j, m in zip(rest, fixed.unbind(1), strict=True):
            rows[j] = m
    return torch.stack(rows, 1), sorted(set(changed) | set(joints))


def _carry(fixed, cur, future, decay):
    """The current frame's local corrections applied to the corrected joints' future locals
    [B, T, K, 3, 3]; with ``decay``, a fraction exp(-t / decay) of each correction's angle."""
    delta = fixed @ cur.transpose(-1, -2)                               # [B, N, 3, 3]
    if not decay:
        return delta[:, None] @ future
    t = torch.arange(1, future.shape[1] + 1, dtype=future.dtype)
    w = torch.exp(-t / decay).expand(delta.shape[1], -1)   # [N, T]: the angle's share per frame
    return fractions(delta, w).transpose(1, 2) @ future


def impose_sixd(out6, window, sites, mode="carry", spread=False):
    """The sensed segments of a PoseModel output [B, T, J, 6] (joint 0 global) set to the world
    rotations the raw window [B, S, N, 15] measures in its last frame; ``mode`` carry or decay
    applies the current frame's local corrections to the forecast too (decay: fading). Only the
    sensed joints' outputs change (and, with ``spread``, the joints above them that SPREAD names)."""
    if mode == "off":
        return out6
    from ..base.dataset import ROT
    b, _, n, _ = window.shape
    joints = sensed_joints(sites)
    measured = window[:, -1, :, ROT].reshape(b, n, 3, 3)
    cur = matrix_from_sixd(out6[:, 0])
    fixed, changed = _correct(cur, measured, joints, spread)
    out = out6.clone()
    out[:, 0, changed] = sixd_from_matrix(fixed[:, changed]).to(out6.dtype)
    if mode in ("carry", "decay") and out6.shape[1] > 1:
        future = matrix_from_sixd(out6[:, 1:, changed])
        moved = _carry(fixed[:, changed], cur[:, changed], future, DECAY_FRAMES if mode == "decay" else None)
        out[:, 1:, changed] = sixd_from_matrix(moved).to(out6.dtype)
    return out


# --- the live form: the same step at batch 1, the current frame on Python floats ---------------

def _axis_angle(m):
    """(unit axis or None, angle) of a 9-tuple rotation, as ``fractions`` reads it."""
    v = (m[7] - m[5], m[2] - m[6], m[3] - m[1])
    s = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) ** 0.5   # 2 sin(angle)
    angle = math.atan2(s / 2, (m[0] + m[4] + m[8] - 1) / 2)
    return ((v[0] / s, v[1] / s, v[2] / s) if s > 1e-6 else None), angle


def _frac(m, t):
    """fractions(m, t) for one rotation and one fraction."""
    axis, angle = _axis_angle(m)
    return mat9.EYE if axis is None else mat9.rodrigues(axis, angle * t)


def _gram(d):
    """matrix_from_sixd of one 6-vector, a 9-tuple."""
    a0, a1, a2, b0, b1, b2 = d
    n = max((a0 * a0 + a1 * a1 + a2 * a2) ** 0.5, 1e-12)
    x0, x1, x2 = a0 / n, a1 / n, a2 / n
    dot = x0 * b0 + x1 * b1 + x2 * b2
    y0, y1, y2 = b0 - dot * x0, b1 - dot * x1, b2 - dot * x2
    n = max((y0 * y0 + y1 * y1 + y2 * y2) ** 0.5, 1e-12)
    y0, y1, y2 = y0 / n, y1 / n, y2 / n
    return (x0, y0, x1 * y2 - x2 * y1, x1, y1, x2 * y0 - x0 * y2, x2, y2, x0 * y1 - x1 * y0)


def _globals_f(rows, joints, known):
    glob = {}
    for j in _ancestors(joints):
        p = skeleton.PARENTS[j]
        glob[j] = known[j] if j in known else rows[j] if p < 0 else mat9.mul(glob[p], rows[j])
    return glob


def correct_floats(rows, measured, joints, spread):
    """_correct on 9-tuples: rows {joint: local} (every ancestor of a sensed joint), measured
    [N] world rotations -> (rows updated in place, the joints whose local changed)."""
    by_joint = {j: k for k, j in enumerate(joints)}
    known = {}
    if spread:
        if 0 in by_joint:
            rows[0] = known[0] = measured[by_joint[0]]
        for stage in SPREAD:
            chains = {skeleton.INDEX[n]: [(skeleton.INDEX[a], share) for a, share in c] for n, c in stage.items()
                      if skeleton.INDEX[n] in by_joint}
            if not chains:
                continue
            glob = _globals_f(rows, sorted(chains), known)
            for j in sorted(chains):
                target = measured[by_joint[j]]
                correction = mat9.mul(target, mat9.t(glob[j]))
                turned = {a: mat9.mul(_frac(correction, share), glob[a]) for a, share in chains[j]}
                turned[j] = target
                for k in sorted(turned):
                    rows[k] = mat9.tmul(turned.get(skeleton.PARENTS[k], glob.get(skeleton.PARENTS[k])), turned[k])
                known.update(turned)
    changed = sorted(known)
    rest = [j for j in joints if j not in changed]
    if rest:
        fixed = {j: measured[by_joint[j]] for j in rest}
        glob = _globals_f(rows, rest, fixed)
        for j in rest:
            p = skeleton.PARENTS[j]
            rows[j] = fixed[j] if p < 0 else mat9.tmul(glob[p], fixed[j])
    return rows, sorted(set(changed) | set(joints))


def _carry_live(out6, fixed6, idx, delta, weights):
    """out6 [T, J, 6] with the changed joints ``idx`` [K] set: frame 0 to fixed6 [K, 6], later
    frames turned by their share of each current correction (delta: axis·angle [K, 3], weights
    [T - 1] the share per frame; all ones for "carry"). Only the first two columns of each
    future rotation are made (Gram-Schmidt) and turned, by Rodrigues' formula with cross
    products: the 6D values need no third column, and the graph stays short."""
    f6 = out6[1:, idx].unflatten(-1, (2, 3))                          # [T-1, K, 2, 3]: the two columns
    x = fn.normalize(f6[..., 0, :], dim=-1)
    b = f6[..., 1, :]
    y = fn.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1)
    v = torch.stack((x, y), -2)
    angle = delta.norm(dim=-1)                                        # [K]
    u = (delta / angle.clamp(min=1e-12)[:, None])[:, None, :].expand_as(v)
    uv = torch.linalg.cross(u, v)
    theta = (weights[:, None] * angle)[..., None, None]               # [T-1, K, 1, 1]
    moved = v + theta.sin() * uv + (1 - theta.cos()) * torch.linalg.cross(u, uv)
    out = out6.clone()
    out[0, idx] = fixed6
    out[1:, idx] = moved.flatten(-2)
    return out


class LiveSensed:
    """``impose_sixd`` for live (batch 1, one window's output [1 + future, J, 6]): the current
    frame's chain solved on Python floats (about 30 small rotations, where torch would spend
    more on dispatch than on arithmetic), the forecast's carry as one traced graph of ~25 ops.
    The same values as impose_sixd within float32 rounding (tests/test_tick.py)."""

    def __init__(self, sites, mode="carry", spread=False, future=FUTURE):
        self.mode, self.spread = mode, spread
        self.joints = sensed_joints(sites)
        self.need = _ancestors(self.joints)
        rows = {j: mat9.EYE for j in self.need}
        self.changed = correct_floats(rows, [mat9.EYE] * len(self.joints), self.joints, spread)[1]
        self.idx = torch.tensor(self.changed)
        t = torch.arange(1, future + 1, dtype=torch.float32)
        self.weights = torch.exp(-t / DECAY_FRAMES) if mode == "decay" else torch.ones(future)
        from ..base.tracing import traced
        k = len(self.changed)
        g = torch.Generator().manual_seed(0)
        example = (torch.randn(1 + future, len(skeleton.PARENTS), 6, generator=g), torch.randn(k, 6, generator=g),
                   self.idx, 0.3 * torch.randn(k, 3, generator=g), self.weights)
        self.carry = traced(lambda *a: (_carry_live(*a),), [example])[0]

    def __call__(self, out6, last):
        """out6 [1 + future, J, 6] (the unheaded output), last [N, 15] the window's newest raw frame."""
        if self.mode == "off":
            return out6
        cur6 = out6[0, self.need].tolist()
        rows = {j: _gram(d) for j, d in zip(self.need, cur6, strict=True)}
        cur = dict(rows)
        measured = [tuple(m) for m in last[:, ROT].tolist()]
        rows, _ = correct_floats(rows, measured, self.joints, self.spread)
        fixed6, delta = [], []
        for j in self.changed:
            m = rows[j]
            fixed6.append((m[0], m[3], m[6], m[1], m[4], m[7]))
            axis, angle = _axis_angle(mat9.mul(m, mat9.t(cur[j])))
            delta.append((0.0, 0.0, 0.0) if axis is None else (axis[0] * angle, axis[1] * angle, axis[2] * angle))
        fixed6 = torch.tensor(fixed6, dtype=out6.dtype)
        if self.mode not in ("carry", "decay") or out6.shape[0] < 2:
            out = out6.clone()
            out[0, self.idx] = fixed6
            return out
        return self.carry(out6, fixed6, self.idx, torch.tensor(delta, dtype=out6.dtype), self.weights)[0]

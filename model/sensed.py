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

import torch

from . import skeleton
from .config import SENSED_MODES
from .rotations import fractions, matrix_from_sixd, sixd_from_matrix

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


def impose(local, measured, joints, carry=True, decay=None, spread=False):
    """local [B, T, J, 3, 3] (joint 0 global), measured [B, N, 3, 3] world rotations of the
    sensed segments at frame 0, joints [N] their indices -> corrected local rotations."""
    out = local.clone()
    fixed, changed = _correct(local[:, 0], measured, joints, spread)
    out[:, 0] = fixed
    if carry and local.shape[1] > 1:
        out[:, 1:, changed] = _carry(fixed[:, changed], local[:, 0, changed], local[:, 1:, changed], decay)
    return out


def impose_sixd(out6, window, sites, mode="carry", spread=False):
    """The same on a PoseModel output [B, T, J, 6], measurements from the raw window
    [B, S, N, 15] (its last frame). Only the sensed joints' outputs change (and, with
    ``spread``, the joints above them that SPREAD names)."""
    if mode == "off":
        return out6
    from .dataset import ROT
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

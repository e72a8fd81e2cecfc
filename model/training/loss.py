"""The training loss (Eqs. 25-26 with the 6D and sensed-segment terms) in one autograd node.

``pose_terms(out, rot, pos, truth, joints)`` gives the three sums train.pose_loss weights: the
joint positions through the canonical FK, the local rotations, and the sensed segments' global
rotations, all from the network's 6D output. It is the maths of
``fk.canonical_fk(rotations.matrix_from_sixd(out))`` (tests/test_bench_train.py holds that
straightforward form and checks the two agree), computed a faster way:

- **structure of arrays.** Every value is laid out ``[joint, component, window·frame]``, so each
  3x3 product over the batch is 27 multiply-adds on contiguous rows of 64·31 numbers instead
  of a batched matmul of 1,984 tiny matrices (8x faster on this CPU).
- **by tree level.** The skeleton's 22 joints sit on 8 levels; FK runs one level at a time
  (every joint of a level in one op), not one joint at a time.
- **hand-written backward.** Gram-Schmidt and FK are differentiated by hand (the adjoints of
  ``x = a/|a|``, ``y = b'/|b'|``, ``z = x × y`` and of ``G_j = G_p L_j``, ``p_j = p_p + G_p o_j``,
  in reverse level order), so autograd records one node instead of a few hundred.

Only training needs the gradient; validation calls the same function without autograd.
"""
import torch

from ..base import fk, skeleton

_EPS = 1e-12   # torch.nn.functional.normalize's


def _levels():
    """Each tree level below the root as (its joints, their parents), each a slice where the
    indices run contiguously (the canonical order is by depth already) or else an index."""
    parents = skeleton.PARENTS
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1

    def run(ids):
        return slice(ids[0], ids[-1] + 1) if ids == list(range(ids[0], ids[-1] + 1)) else torch.tensor(ids)

    out = []
    for d in range(1, max(depth) + 1):
        js = [j for j in range(len(parents)) if depth[j] == d]
        out.append((run(js), run([parents[j] for j in js])))
    return out


LEVELS = _levels()   # (joints, their parents) of each tree level below the root


def _add_at(t, index, values):
    """t[index] += values, for a slice or an index with repeats."""
    if isinstance(index, slice):
        t[index] += values
    else:   # values may be a view of t (another level's rows): index_add_ refuses any shared storage
        t.index_add_(0, index, values.clone() if values._base is t else values)


def soa(t, lead):
    """[B, T, J, *c] -> [J, *c, B·T] (contiguous): the layout this module computes in."""
    n = t.dim()
    return t.permute(*range(lead, n), *range(lead)).reshape(*t.shape[lead:], -1).contiguous()


def _mm(a, b):
    """[k, 3, 3, N] @ [k, 3, 3, N], per column n."""
    return (a.unsqueeze(3) * b.unsqueeze(1)).sum(2)


def _mv(a, v):
    """[k, 3, 3, N] @ [k, 3] (a constant vector per joint) -> [k, 3, N]."""
    return (a * v[:, None, :, None]).sum(2)


def _cross(a, b):   # [.., 3, N] x [.., 3, N]
    a0, a1, a2 = a.unbind(-2)
    b0, b1, b2 = b.unbind(-2)
    return torch.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), -2)


def _gram_schmidt(o):
    """o [J, 6, N] -> (x, y, their norms before normalising, the dot, M [J, 3, 3, N])."""
    a, b = o[:, :3], o[:, 3:]
    na = a.square().sum(1, keepdim=True).sqrt().clamp(min=_EPS)
    x = a / na
    dot = (x * b).sum(1, keepdim=True)
    bp = b - dot * x
    nb = bp.square().sum(1, keepdim=True).sqrt().clamp(min=_EPS)
    y = bp / nb
    m = torch.stack((x, y, _cross(x, y)), 2)   # columns x, y, z
    return x, y, na, nb, dot, m


def _fk(m, off):
    """Local rotations m [J, 3, 3, N] -> positions [J, 3, N] (pelvis at 0), globals [J, 3, 3, N]."""
    g = torch.empty_like(m)
    p = torch.empty(m.shape[0], 3, m.shape[-1], dtype=m.dtype)
    g[0], p[0] = m[0], 0.0
    for js, ps in LEVELS:
        gp = g[ps]
        g[js] = _mm(gp, m[js])
        p[js] = p[ps] + _mv(gp, off[js])
    return p, g


class _PoseTerms(torch.autograd.Function):
    @staticmethod
    def forward(ctx, out, rot, pos, truth, joints):
        o = soa(out, 2)                                   # [J, 6, N]
        off = fk.canonical_offsets(o.dtype)
        x, y, na, nb, dot, m = _gram_schmidt(o)
        p, g = _fk(m, off)
        dp, dm = p - soa(pos, 2), m - soa(rot, 2)
        terms = [dp.square().sum(), dm.square().sum()]
        dg = None
        if truth is not None:
            dg = g[joints] - soa(truth, 2)
            terms.append(dg.square().sum())
        ctx.save_for_backward(o, x, y, na, nb, dot, m, g, dp, dm, dg if dg is not None else torch.empty(0))
        ctx.joints, ctx.shape, ctx.has_truth = joints, out.shape, truth is not None
        return torch.stack(terms)

    @staticmethod
    def backward(ctx, grad):
        o, x, y, na, nb, dot, m, g, dp, dm, dg = ctx.saved_tensors
        off = fk.canonical_offsets(o.dtype)
        gp = 2 * grad[0] * dp                               # d/dp of the position sum
        gm = 2 * grad[1] * dm                               # d/dm of the rotation sum
        gg = torch.zeros_like(g)
        if ctx.has_truth:
            gg.index_add_(0, ctx.joints, 2 * grad[2] * dg)
        # FK, in reverse level order: G_j = G_p M_j, p_j = p_p + G_p off_j
        for js, ps in reversed(LEVELS):
            gj, pj, gpar = gg[js], gp[js], g[ps]
            gm[js] += (gpar.unsqueeze(3) * gj.unsqueeze(2)).sum(1)                         # G_pᵀ dG_j
            back = (gj.unsqueeze(2) * m[js].unsqueeze(1)).sum(3) + pj.unsqueeze(2) * off[js][:, None, :, None]
            _add_at(gg, ps, back)                                                          # dG_j M_jᵀ + dp_j off_jᵀ
            _add_at(gp, ps, pj)
        gm[0] += gg[0]
        # Gram-Schmidt: z = x × y, y = b'/|b'|, b' = b - (x·b) x, x = a/|a|
        b = o[:, 3:]
        gx, gy, gz = gm.unbind(2)
        gx = gx + _cross(y, gz)
        gy = gy + _cross(gz, x)
        gbp = (gy - (gy * y).sum(1, keepdim=True) * y) / nb
        gbp = torch.where(nb > _EPS, gbp, gy / nb)
        gbx = (gbp * x).sum(1, keepdim=True)
        gb = gbp - gbx * x
        gx = gx - dot * gbp - gbx * b
        ga = (gx - (gx * x).sum(1, keepdim=True) * x) / na
        ga = torch.where(na > _EPS, ga, gx / na)
        go = torch.cat((ga, gb), 1)                          # [J, 6, N]
        bsz, t = ctx.shape[:2]
        return go.reshape(*go.shape[:2], bsz, t).permute(2, 3, 0, 1), None, None, None, None


def pose_terms(out, rot, pos, truth=None, joints=None):
    """out [B, T, J, 6] 6D local rotations; rot [B, T, J, 3, 3], pos [B, T, J, 3] (pelvis at 0)
    the targets; truth [B, T, n, 3, 3] the true global rotations of ``joints`` (or None).
    Returns the sums [3] (or [2] without truth) of the squared errors: joint positions, local
    rotations, the joints' global rotations."""
    js = None if truth is None else torch.as_tensor(joints, dtype=torch.long)
    return _PoseTerms.apply(out, rot, pos, truth, js)

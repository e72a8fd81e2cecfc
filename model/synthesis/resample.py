"""Resampling sensor trajectories to the model's 60 Hz, before differencing."""
import math

import torch

from ..base.constants import RATE
from ..base.rotations import matrix_to_quat, quat_to_matrix, slerp


def resample(r, p, fps, rate=RATE):
    """r [T, ..., 3, 3], p [T, ..., 3] sampled at fps -> the same at `rate`.

    Integer ratios (120 -> 60) keep every k-th frame, as the paper does.
    Other rates interpolate: Catmull-Rom cubics for positions (linear ones would
    make Eq. 1 read zero between source frames and double on them), slerp for rotations.
    """
    ratio = fps / rate
    if abs(ratio - round(ratio)) < 1e-3 and round(ratio) >= 1:
        k = int(round(ratio))
        return r[::k], p[::k]
    n = r.shape[0]
    count = int(math.floor((n - 1) / ratio + 1e-9)) + 1
    t = torch.arange(count, dtype=p.dtype) * ratio
    i0 = t.floor().long().clamp(max=n - 1)
    i1 = (i0 + 1).clamp(max=n - 1)
    w = (t - i0.to(p.dtype)).reshape((-1,) + (1,) * (p.dim() - 1))
    p0, p1 = p[i0], p[i1]
    shape = (-1,) + (1,) * (p.dim() - 1)
    # Past the ends, extend the end segment straight on.
    before = torch.where((i0 > 0).reshape(shape), p[(i0 - 1).clamp(min=0)], 2 * p0 - p1)
    after = torch.where((i1 + 1 < n).reshape(shape), p[(i1 + 1).clamp(max=n - 1)], 2 * p1 - p0)
    w2, w3 = w * w, w * w * w
    p_out = 0.5 * (2 * p0 + (p1 - before) * w + (2 * before - 5 * p0 + 4 * p1 - after) * w2
                   + (3 * p0 - 3 * p1 + after - before) * w3)
    q = matrix_to_quat(r)
    q_out = slerp(q[i0], q[i1], w)
    return quat_to_matrix(q_out), p_out

"""Resampling sensor trajectories to the model's 60 Hz, before differencing."""
import math

import torch

from .rotations import matrix_to_quat, quat_to_matrix, slerp

RATE = 60.0


def resample(r, p, fps, rate=RATE):
    """r [T, ..., 3, 3], p [T, ..., 3] sampled at fps -> the same at `rate`.

    Integer ratios (120 -> 60) keep every k-th frame, as the paper does.
    Other rates interpolate: linear for positions, slerp for rotations.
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
    p_out = p[i0] * (1 - w) + p[i1] * w
    q = matrix_to_quat(r)
    q_out = slerp(q[i0], q[i1], w)
    return quat_to_matrix(q_out), p_out

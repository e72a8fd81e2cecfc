"""Left/right mirroring of training windows (augmentation): reflect the world in X.

With M = diag(-1, 1, 1): rotations R -> M R M, world accelerations a -> M a,
body-frame angular velocity w -> -M w (a pseudo-vector), and every left site or
joint trades places with its right twin. The canonical skeleton is symmetric,
so mirrored rotations pose it exactly.
"""
import torch

from ..base import skeleton
from ..base.dataset import ACC, GYRO, ROT

_M = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))


def twin(name):
    for a, b in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(a):
            return b + name[len(a):]
    return name


def permutation(names):
    index = {n: i for i, n in enumerate(names)}
    return [index.get(twin(n), i) for i, n in enumerate(names)]


def mirror(x, rot, sites):
    """x [B, S, N, 15] raw IMU windows, rot [B, T, J, 3, 3] local rotations -> mirrored copies."""
    m = _M.to(x.dtype)
    b, s, n, _ = x.shape
    x = x[:, :, permutation(sites)]
    r = m @ x[..., ROT].reshape(b, s, n, 3, 3) @ m
    acc = x[..., ACC] * m.diagonal()
    gyro = -x[..., GYRO] * m.diagonal()
    x = torch.cat((r.reshape(b, s, n, 9), acc, gyro), -1)
    rot = m.to(rot.dtype) @ rot[:, :, permutation(skeleton.JOINTS)] @ m.to(rot.dtype)
    return x, rot

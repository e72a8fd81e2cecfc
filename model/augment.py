"""Training augmentation: what real IMUs do that synthetic ones don't.

Defaults are typical of consumer MEMS parts (BNO055/ICM-20948 class) at 60 Hz.
"""
import torch

from .rotations import matrix_from_axis_angle

DEFAULTS = {
    "acc_noise": 0.05,        # m/s^2 white noise (std)
    "gyro_noise": 0.01,       # rad/s white noise
    "acc_bias_walk": 0.002,   # m/s^2 per frame random-walk step
    "gyro_bias_walk": 0.0005,  # rad/s per frame
    "orient_noise": 0.01,     # rad, per-frame orientation jitter
    "mount_error": 0.09,      # rad (about 5 deg), one fixed rotation per sensor and clip
    "pos_jitter": 0.001,      # m, position jitter (enters acceleration through Eq. 1)
}


def corrupt(imu, seed=0, params=None, fps=60.0):
    """imu [T, N, 15] -> a noisy copy, reproducible from `seed`."""
    p = dict(DEFAULTS, **(params or {}))
    g = torch.Generator().manual_seed(seed)
    t, n = imu.shape[:2]

    def randn(*shape):
        return torch.randn(*shape, generator=g, dtype=imu.dtype)

    rot = imu[..., :9].reshape(t, n, 3, 3)
    acc, gyro = imu[..., 9:12], imu[..., 12:15]
    mount = matrix_from_axis_angle(randn(n, 3) * p["mount_error"])        # sensor-to-true-sensor
    jitter = matrix_from_axis_angle(randn(t, n, 3) * p["orient_noise"])
    rot = jitter @ rot @ mount
    gyro = (mount.transpose(-1, -2) @ gyro.unsqueeze(-1)).squeeze(-1)
    dt = 1.0 / fps
    pos = randn(t + 2, n, 3) * p["pos_jitter"]
    acc = acc + (pos[:-2] + pos[2:] - 2 * pos[1:-1]) / (dt * dt)
    acc = acc + randn(t, n, 3) * p["acc_noise"] + torch.cumsum(randn(t, n, 3) * p["acc_bias_walk"], 0)
    gyro = gyro + randn(t, n, 3) * p["gyro_noise"] + torch.cumsum(randn(t, n, 3) * p["gyro_bias_walk"], 0)
    return torch.cat((rot.reshape(t, n, 9), acc, gyro), -1)


def corrupt_windows(x, generator, params=None):
    """x [B, S, N, 15] -> noisy copy; each window gets its own mounting errors and bias walk."""
    b, s, n, f = x.shape
    seed = int(torch.randint(0, 2 ** 31 - 1, (1,), generator=generator))
    flat = x.permute(1, 0, 2, 3).reshape(s, b * n, f)
    return corrupt(flat, seed=seed, params=params).reshape(s, b, n, f).permute(1, 0, 2, 3)

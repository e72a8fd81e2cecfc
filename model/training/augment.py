"""Training augmentation: what real IMUs do that synthetic ones don't.

Defaults come from the still first second of the real x-io log in
../shared/mocap/xio_imu_mocap_real_imu (`dualpose bench fidelity` reads it): white noise
std 0.02-0.07 m/s^2 and 0.003-0.024 rad/s, offsets up to 0.06 m/s^2 and 0.013 rad/s per
sensor. Position jitter is not modelled: through Eq. 1 even 1 mm becomes 9 m/s^2 per axis,
far above what a sensor reads; accelerations get their noise directly.
"""
import torch

from ..base import dataset
from ..base.rotations import matrix_from_axis_angle, matrix_to_quat, quat_to_matrix, slerp

DEFAULTS = {
    "acc_noise": 0.05,        # m/s^2 white noise (std)
    "gyro_noise": 0.01,       # rad/s white noise
    "acc_bias_walk": 0.002,   # m/s^2 per frame random-walk step
    "gyro_bias_walk": 0.0005,  # rad/s per frame
    "acc_bias": 0.03,         # m/s^2 constant offset per sensor and clip (std)
    "gyro_bias": 0.008,       # rad/s
    "orient_noise": 0.01,     # rad, per-frame orientation jitter
    "mount_error": 0.09,      # rad (about 5 deg), one fixed rotation per sensor and clip
}


def corrupt(imu, seed=0, params=None):
    """imu [T, N, 15] -> a noisy copy, reproducible from `seed`."""
    p = dict(DEFAULTS, **(params or {}))
    g = torch.Generator().manual_seed(seed)
    t, n = imu.shape[:2]

    def randn(*shape):
        return torch.randn(*shape, generator=g, dtype=imu.dtype)

    rot, acc, gyro = dataset.split(imu)
    mount = matrix_from_axis_angle(randn(n, 3) * p["mount_error"])        # sensor-to-true-sensor
    jitter = matrix_from_axis_angle(randn(t, n, 3) * p["orient_noise"])
    rot = jitter @ rot @ mount
    gyro = (mount.transpose(-1, -2) @ gyro.unsqueeze(-1)).squeeze(-1)
    acc = acc + randn(n, 3) * p["acc_bias"] + randn(t, n, 3) * p["acc_noise"] \
        + torch.cumsum(randn(t, n, 3) * p["acc_bias_walk"], 0)
    gyro = gyro + randn(n, 3) * p["gyro_bias"] + randn(t, n, 3) * p["gyro_noise"] \
        + torch.cumsum(randn(t, n, 3) * p["gyro_bias_walk"], 0)
    return dataset.join(rot, acc, gyro)


def corrupt_windows(x, generator, params=None):
    """x [B, S, N, 15] -> noisy copy; each window gets its own mounting errors and bias walk."""
    b, s, n, f = x.shape
    seed = int(torch.randint(0, 2 ** 31 - 1, (1,), generator=generator))
    flat = x.permute(1, 0, 2, 3).reshape(s, b * n, f)
    return corrupt(flat, seed=seed, params=params).reshape(s, b, n, f).permute(1, 0, 2, 3)


def time_warp(clip, factor):
    """A dataset clip played ``factor`` times as fast (tempo variety; 0.8-1.25 in training).

    Rotations slerp between the source frames; what is a time derivative scales with it, since
    d/dt p(factor·t) = factor·p' and d²/dt² = factor²·p'': accelerations by factor², angular and
    root velocities by factor. Contacts take the nearer source frame's label. Only the keys
    training reads are warped (imu, rotations, contact, root_velocity)."""
    t = clip["imu"].shape[0]
    u = torch.arange(0.0, t - 1 + 1e-9, factor, dtype=torch.float64)
    i0 = u.floor().long().clamp(max=t - 1)
    i1 = (i0 + 1).clamp(max=t - 1)
    w = u - i0.double()

    def lerp(x):
        wx = w.reshape(-1, *[1] * (x.dim() - 1)).to(x.dtype)
        return x[i0] + (x[i1] - x[i0]) * wx

    def slerp_matrices(m):
        q = matrix_to_quat(m.double())
        wq = w.reshape(-1, *[1] * (q.dim() - 1))
        return quat_to_matrix(slerp(q[i0], q[i1], wq)).to(m.dtype)

    rot, acc, gyro = dataset.split(clip["imu"])
    out = dict(clip, imu=dataset.join(slerp_matrices(rot), lerp(acc) * factor ** 2, lerp(gyro) * factor),
               rotations=slerp_matrices(clip["rotations"]),
               source=dict(clip["source"], time_warp=factor))
    if "contact" in clip:
        out["contact"] = clip["contact"][torch.where(w < 0.5, i0, i1)]
    if "root_velocity" in clip:
        out["root_velocity"] = lerp(clip["root_velocity"]) * factor
    return out


def scale_bodies(x, root_velocity, generator, spread):
    """A body ``s`` times the size moving the same way, s ~ U(1 - spread, 1 + spread) per window:
    every position scales by s, so (gravity-free) accelerations and the root velocity do too;
    orientations and angular velocities do not. x [B, S, N, 15]; root_velocity [B, ..., 3] or None."""
    s = 1.0 + (torch.rand(x.shape[0], generator=generator, dtype=x.dtype) * 2.0 - 1.0) * spread
    x = x.clone()
    x[..., dataset.ACC] *= s[:, None, None, None]
    if root_velocity is not None:
        root_velocity = root_velocity * s.reshape(-1, *[1] * (root_velocity.dim() - 1)).to(root_velocity.dtype)
    return x, root_velocity

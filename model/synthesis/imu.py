"""Virtual IMU signals from sensor trajectories, by the paper's equations.

Eq. 1:    a_t = (p_{t-1} + p_{t+1} - 2 p_t) / dt^2        (world frame, gravity-free)
Eqs. 2-3: w_t = axis_angle(R_{t-1}^T R_{t+1}) / (2 dt)      (sensor frame, like a gyro)

Eq. 1 on mocap amplifies the markers' ~1 mm noise by 1/dt^2 into accelerations several
times what a body-worn sensor reads. So the recipe (``RECIPE``) first low-passes the
positions with a Gaussian of ``acc_smooth_frames`` (sigma, 60 Hz frames; 2 -> -3 dB at
4 Hz), then differences over the wider stencil of TransPose,
a_t = (p_{t-n} + p_{t+n} - 2 p_t) / (n dt)^2, which is Eq. 1 smoothed by a triangle of
2n - 1 frames. ``PAPER`` (n = 1, no low-pass) is Eq. 1 itself. Both are centred: they look
n + 3 sigma frames (10 frames, 167 ms) ahead. That is fine, because synthesis sees the whole
clip and live mode reads accelerations from the sensors, never from positions. Near the
ends of a clip the stencil narrows and the low-pass holds the end value.

Both are central differences, so the first and last frame of a clip have no
value: the features cover frames 1..T-2 and callers trim their ground truth
to the same frames (`interior`).
"""
import math

import torch

from ..base.rotations import axis_angle_from_matrix

# The synthesis recipe: what a checkpoint was trained on (checkpoint.fingerprint). Bump
# VERSION when the IMU equations change in a way these keys do not name.
VERSION = 2
RECIPE = {"version": VERSION, "acc_stencil": 4, "acc_smooth_frames": 2.0}
PAPER = {"version": VERSION, "acc_stencil": 1, "acc_smooth_frames": 0.0}


def lowpass(p, sigma):
    """Zero-phase Gaussian low-pass of p [T, ..., 3] along time (sigma in frames; 0: none)."""
    if sigma <= 0:
        return p
    k = int(math.ceil(3 * sigma))
    x = torch.arange(-k, k + 1, dtype=p.dtype)
    w = torch.exp(-0.5 * (x / sigma) ** 2)
    flat = p.reshape(p.shape[0], -1).T.unsqueeze(1)
    flat = torch.nn.functional.pad(flat, (k, k), mode="replicate")
    out = torch.nn.functional.conv1d(flat, (w / w.sum()).view(1, 1, -1))
    return out.squeeze(1).T.reshape(p.shape)


def acceleration(p, dt, stencil=1):
    """p [T, ..., 3] -> [T-2, ..., 3] m/s^2, over a stencil of +-n frames (n = 1: Eq. 1)."""
    t = p.shape[0]
    c = torch.arange(1, t - 1)
    n = torch.minimum(torch.full_like(c, int(stencil)), torch.minimum(c, t - 1 - c))
    scale = (n.to(p.dtype) * dt).reshape((-1,) + (1,) * (p.dim() - 1))
    return (p[c - n] + p[c + n] - 2 * p[c]) / (scale * scale)


def angular_velocity(r, dt):
    """r [T, ..., 3, 3] world-from-sensor -> [T-2, ..., 3] rad/s in the sensor frame."""
    rel = r[:-2].transpose(-1, -2) @ r[2:]
    return axis_angle_from_matrix(rel) / (2 * dt)


def features(r, p, fps, recipe=None):
    """Rotation (9, row-major), acceleration (3), angular velocity (3) per sensor.

    r [T, N, 3, 3], p [T, N, 3] at `fps` -> [T-2, N, 15]; recipe: RECIPE (default) or PAPER.
    """
    recipe = recipe or RECIPE
    dt = 1.0 / fps
    rot = r[1:-1].reshape(r.shape[0] - 2, r.shape[1], 9)
    acc = acceleration(lowpass(p, recipe["acc_smooth_frames"]), dt, recipe["acc_stencil"])
    return torch.cat((rot, acc, angular_velocity(r, dt)), -1)


def interior(x):
    """The frames that have IMU features (drop the first and the last)."""
    return x[1:-1]

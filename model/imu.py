"""Virtual IMU signals from sensor trajectories, by the paper's equations.

Eq. 1:    a_t = (p_{t-1} + p_{t+1} - 2 p_t) / dt^2        (world frame, gravity-free)
Eqs. 2-3: w_t = axis_angle(R_{t-1}^T R_{t+1}) / (2 dt)      (sensor frame, like a gyro)

Both are central differences, so the first and last frame of a clip have no
value: the features cover frames 1..T-2 and callers trim their ground truth
to the same frames (`interior`).
"""
import torch

from .rotations import axis_angle_from_matrix

FEATURES = 15


def acceleration(p, dt):
    """p [T, ..., 3] -> [T-2, ..., 3] m/s^2."""
    return (p[:-2] + p[2:] - 2 * p[1:-1]) / (dt * dt)


def angular_velocity(r, dt):
    """r [T, ..., 3, 3] world-from-sensor -> [T-2, ..., 3] rad/s in the sensor frame."""
    rel = r[:-2].transpose(-1, -2) @ r[2:]
    return axis_angle_from_matrix(rel) / (2 * dt)


def features(r, p, fps):
    """Rotation (9, row-major), acceleration (3), angular velocity (3) per sensor.

    r [T, N, 3, 3], p [T, N, 3] at `fps` -> [T-2, N, 15].
    """
    dt = 1.0 / fps
    rot = r[1:-1].reshape(r.shape[0] - 2, r.shape[1], 9)
    return torch.cat((rot, acceleration(p, dt), angular_velocity(r, dt)), -1)


def interior(x):
    """The frames that have IMU features (drop the first and the last)."""
    return x[1:-1]

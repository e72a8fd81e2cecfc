"""What a real sensor would report for a virtual one: the inverse of calibration.

For replays and tests. A virtual sensor B has world rotation R_MB, free acceleration a_M
(m/s², world) and angular velocity ω_B (its own frame), as synthesis makes them. A real
one strapped with mounting R_BS (B -> S) in an inertial frame yawed by R_IM reports
    R_IS = R_IM · R_MB · R_BS
    a_S  = R_ISᵀ (R_IM a_M + g ẑ)     specific force: +1 g up at rest
    ω_S  = R_BSᵀ ω_B
so that calibration (calibration.py) recovers R_SB = R_BSᵀ and R_MI = R_IMᵀ.
"""
import math
import random

import torch

from ....model.base.constants import G
from ....model.base.rotations import matrix_from_axis_angle, matrix_to_quat
from ..calibration import UP, targets, yaw_matrix


def random_mounts(n, seed, max_tilt_deg=30.0, pose_rot=None):
    """(R_BS [n, 3, 3], R_IM [3, 3]): straps tilted about axes that are horizontal in the
    calibration pose (pose_rot [n, 3, 3], its R_MB; default the T-pose's, identity), so each
    sensor's heading matches its virtual sensor's, as docs/live.md asks; the inertial frame
    gets a random heading."""
    rng = random.Random(seed)
    mounts = []
    for k in range(n):
        a = rng.uniform(0, 2 * math.pi)
        tilt = math.radians(rng.uniform(-max_tilt_deg, max_tilt_deg))
        axis = torch.tensor((math.cos(a), math.sin(a), 0.0), dtype=torch.float64)
        m = matrix_from_axis_angle(axis * tilt)  # in the world, at the pose
        if pose_rot is not None:
            p = pose_rot[k].to(torch.float64)
            m = p.T @ m @ p
        mounts.append(m)
    return torch.stack(mounts), yaw_matrix(rng.uniform(-math.pi, math.pi))


def reading_tensors(rot, acc, gyro, mount=None, heading=None):
    """rot [T, N, 3, 3] R_MB, acc [T, N, 3] a_M, gyro [T, N, 3] ω_B -> what each sensor reports:
    (quat S->I [T, N, 4], specific force a_S [T, N, 3], ω_S [T, N, 3]), float64."""
    rot, acc, gyro = rot.to(torch.float64), acc.to(torch.float64), gyro.to(torch.float64)
    n = rot.shape[1]
    mount = torch.eye(3, dtype=torch.float64).expand(n, 3, 3) if mount is None else mount.to(torch.float64)
    heading = torch.eye(3, dtype=torch.float64) if heading is None else heading.to(torch.float64)
    r_is = heading @ rot @ mount
    a_i = (heading @ acc.unsqueeze(-1)).squeeze(-1) + G * UP
    a_s = (r_is.transpose(-1, -2) @ a_i.unsqueeze(-1)).squeeze(-1)
    w_s = (mount.transpose(-1, -2) @ gyro.unsqueeze(-1)).squeeze(-1)
    return matrix_to_quat(r_is), a_s, w_s


def sensor_readings(rot, acc, gyro, mount=None, heading=None, with_gyro=True):
    """reading_tensors as frames for devices.emulator.Emulator: per frame, per sensor
    (quat S->I, specific force a_S, ω_S or None)."""
    q, a_s, w_s = reading_tensors(rot, acc, gyro, mount, heading)
    n = rot.shape[1]
    frames = []
    for t in range(rot.shape[0]):
        qs, accs, ws = q[t].tolist(), a_s[t].tolist(), w_s[t].tolist()
        frames.append([(tuple(qs[s]), tuple(accs[s]), tuple(ws[s]) if with_gyro else None) for s in range(n)])
    return frames


def pose_readings(sites, pose, mount=None, heading=None, with_gyro=True):
    """One frame: the sensors at rest in a calibration pose (what a replay holds first)."""
    rot = targets(sites, pose).unsqueeze(0)
    zero = torch.zeros(1, len(sites), 3, dtype=torch.float64)
    return sensor_readings(rot, zero, zero, mount, heading, with_gyro)[0]

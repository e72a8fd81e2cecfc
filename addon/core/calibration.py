"""Calibration: real sensor readings -> the virtual sensor frames the model was trained on.

Frames: S the physical sensor, I its inertial (fusion) frame, Z up, M the model world
(Blender's, the wearer facing -Y at calibration) and B the virtual sensor of synthesis,
whose world rotation is its segment's canonical global rotation (model/synthesis/placement.py).

    R_MB = R_MI · R_IS · R_SB
    R_IS   what the device reports (its quaternion)
    R_MI   heading: yaw only, because I and M are both Z up
    R_SB   mounting: where B sits in S; constant, found from a held pose:
           R_SB = (R_MI R_IS(T))ᵀ · R_MB(T), R_MB(T) the pose's known segment rotations
    a_M  = R_MI (R_IS a_S − g ẑ)    free acceleration, world, m/s²
    ω_B  = R_SBᵀ ω_S               angular velocity in B, as synthesis computes it

Heading is not observable from one pose: a sensor turned about the vertical on its strap
looks like the wearer facing elsewhere. It is taken from sensors assumed strapped with their
heading matching the virtual sensor's (x to the wearer's left, y backwards in the T-pose;
any tilt is fine, see docs/live.md): the pelvis one, or a least-squares yaw over all.
Heading is held per sensor so a yaw reset can correct each 6-axis part's own drift.
"""
import math

import torch

from ...model.base import retarget, skeleton
from ...model.base.constants import G
from ...model.base.errors import DualPoseError
from ...model.base.rotations import quat_to_matrix

POSES = ("tpose", "npose")
HEADINGS = ("mean", "pelvis", "none")
MAX_SPREAD_DEG = 8.0  # more motion than this during the hold spoils R_SB
MAX_TILT_DEG = 15.0  # orientation vs accelerometer "up" disagreement: not a Z-up fusion frame
UP = torch.tensor((0.0, 0.0, 1.0), dtype=torch.float64)


class CalibrationError(DualPoseError):
    """The hold could not be used; the message says what to do."""


def _rot_y(deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return torch.tensor(((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c)), dtype=torch.float64)


def pose_locals(pose):
    """Canonical local rotations [J, 3, 3] of a calibration pose.

    T-pose: the canonical rest (all identity). N-pose: arms straight down, palms on the thighs
    (the shoulders turned 90 degrees about the forward axis)."""
    if pose not in POSES:
        raise ValueError(f"calibration pose must be one of {POSES}, not {pose!r}")
    local = torch.eye(3, dtype=torch.float64).repeat(len(skeleton.JOINTS), 1, 1)
    if pose == "npose":
        local[skeleton.INDEX["left_shoulder"]] = _rot_y(90.0)
        local[skeleton.INDEX["right_shoulder"]] = _rot_y(-90.0)
    return local


def targets(sites, pose):
    """R_MB(T) [N, 3, 3]: each site's segment rotation in the pose (its virtual sensor's)."""
    glob = retarget.to_global(pose_locals(pose))
    return torch.stack([glob[skeleton.INDEX[skeleton.SITE_SEGMENT[s]]] for s in sites])


def yaw_of(m):
    """The yaw angle [...] of the rotation about Z closest to m [..., 3, 3] (least squares)."""
    return torch.atan2(m[..., 1, 0] - m[..., 0, 1], m[..., 0, 0] + m[..., 1, 1])


def yaw_matrix(angle):
    angle = torch.as_tensor(angle, dtype=torch.float64)
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack((c, -s, zero, s, c, zero, zero, zero, one), -1).reshape(angle.shape + (3, 3))


def mean_quat(q):
    """Mean [4] of unit quaternions [K, 4] (sign-aligned to the first; fine for a hold)."""
    q = q.to(torch.float64)
    q = torch.where((q * q[:1]).sum(-1, keepdim=True) < 0, -q, q)
    m = q.mean(0)
    return m / m.norm()


def angle_deg(a, b):
    """Angle in degrees between rotation matrices [..., 3, 3]."""
    tr = (a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.rad2deg(torch.acos(((tr - 1) / 2).clamp(-1.0, 1.0)))


class Calibration:
    """heading R_MI [N, 3, 3] (yaw only), mount R_SB [N, 3, 3], and the pose it came from."""

    def __init__(self, heading, mount, pose=None):
        self.heading = heading.to(torch.float64)
        self.mount = mount.to(torch.float64)
        self.pose = pose

    @classmethod
    def identity(cls, n):
        eye = torch.eye(3, dtype=torch.float64).repeat(n, 1, 1)
        return cls(eye, eye.clone(), None)

    @property
    def calibrated(self):
        return self.pose is not None

    def orientation(self, r_is):
        """R_MB [N, 3, 3] from the reported R_IS [N, 3, 3] (the live frame's own float path:
        frames.FrameBuilder)."""
        return self.heading.to(r_is.dtype) @ r_is @ self.mount.to(r_is.dtype)

    # --- from a hold ---
    @classmethod
    def from_hold(cls, sites, quats, accs, pose="tpose", heading="mean", seconds=None):
        """Calibrate from ~2 s of a held pose (``seconds``: its length, for the messages).

        quats: per sensor [K, 4] w-first S->I quaternions; accs: per sensor [K, 3] specific
        force (m/s²) or None. heading: "mean" (least-squares yaw over all sensors), "pelvis"
        (the pelvis sensor's) or "none" (I is already the model world: emulators, replays).
        """
        if heading not in HEADINGS:
            raise ValueError(f"heading must be one of {HEADINGS}, not {heading!r}")
        want = targets(sites, pose)
        r_is = []
        for site, q, a in zip(sites, quats, accs, strict=True):
            r_is.append(_check_hold(site, q, a, seconds))
        r_is = torch.stack(r_is)
        h = torch.eye(3, dtype=torch.float64)
        if heading != "none":
            m = want @ r_is.transpose(-1, -2)  # R_MI if each strap had no yaw offset
            if heading == "pelvis":
                m = m[[sites.index("pelvis") if "pelvis" in sites else 0]]
            h = yaw_matrix(torch.atan2((m[:, 1, 0] - m[:, 0, 1]).sum(), (m[:, 0, 0] + m[:, 1, 1]).sum()))
        heads = h.expand(len(sites), 3, 3).clone()
        mount = (heads @ r_is).transpose(-1, -2) @ want
        return cls(heads, mount, pose)

    def reset_yaw(self, sites, quats, pose=None):
        """Per-sensor heading correction with the wearer back in the calibration pose
        (quats: per sensor [K, 4], a short still moment is enough). Returns a new Calibration."""
        pose = pose or self.pose or "tpose"
        want = targets(sites, pose)
        r_is = torch.stack([quat_to_matrix(mean_quat(torch.as_tensor(q))) for q in quats])
        fix = yaw_matrix(yaw_of(want @ (self.orientation(r_is)).transpose(-1, -2)))
        return Calibration(fix @ self.heading, self.mount, pose)

    # --- storage (checkpoint-style plain dict; Object.dualpose keeps heading and mounts) ---
    def state(self):
        return {"heading": self.heading.clone(), "mount": self.mount.clone(), "pose": self.pose or ""}


def _check_hold(site, q, a, seconds=None):
    """Mean R_IS [3, 3] of a hold, after checking it is still, non-empty and Z up."""
    q = torch.as_tensor(q, dtype=torch.float64).reshape(-1, 4)
    if q.shape[0] < 5:
        raise CalibrationError(f"calibration: no data from the {site} sensor during the hold: "
                               "check its port binding and that it is streaming")
    mean = quat_to_matrix(mean_quat(q))
    spread = float(angle_deg(quat_to_matrix(q), mean).max())
    if spread > MAX_SPREAD_DEG:
        raise CalibrationError(f"calibration: the {site} sensor turned {spread:.0f} degrees during the hold: "
                               "hold the pose still for the whole "
                               + (f"{seconds:g} s" if seconds is not None else "hold") + " and calibrate again")
    if a is not None:
        a = torch.as_tensor(a, dtype=torch.float64).reshape(-1, 3).mean(0)
        g = float(a.norm())
        if not 0.8 * G < g < 1.2 * G:
            raise CalibrationError(f"calibration: the {site} sensor reads {g:.2f} m/s² at rest, not 9.81: "
                                   "wrong protocol (acceleration units) or the sensor is moving")
        up = mean @ (a / g)
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(up @ UP)))))
        if tilt > MAX_TILT_DEG:
            raise CalibrationError(
                f"calibration: the {site} sensor's orientation and accelerometer disagree on 'up' by "
                f"{tilt:.0f} degrees: its fusion frame is not Z-up (see docs/live.md, Axes)")
    return mean

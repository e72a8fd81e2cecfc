"""What a real wearer does to six sensors' reports (issue 32): each perturbation as a model of
its effect, on the synthesized clip or on the stream of readings a live session receives.

Two levels, both pure torch (no bpy):

- **the body and the straps** (through synthesis, at the moved point): a rig record (the sampled
  bone world transforms of one mocap clip and what synthesis needs, made once in Blender by
  addon/bench/robustness.py) is synthesized again with each sensor moved along its segment,
  turned about the limb (its outward offset and its frame turned together: the sensor sits on
  another side of the limb), or on a skeleton scaled as a whole (``synth``);
- **the readings** (``Stream``: per sample row and sensor a time, quaternion S->I, specific force
  and rate, as emulate.py makes them): an imperfect calibration hold, heading drift of 6-axis
  fusion, accelerometer scale and gyro bias, a lost sensor, other sample rates with timestamp jitter.

Frames as in calibration.py and emulate.py: R_IS = R_IM · R_MB · R_BS, a_S = R_ISᵀ (R_IM a_M + g ẑ),
ω_S = R_BSᵀ ω_B.
"""
import math
from dataclasses import dataclass, replace

import torch

from ....model.base import retarget, skeleton
from ....model.base.constants import RATE
from ....model.base.rotations import matrix_from_axis_angle, matrix_to_quat, quat_to_matrix, slerp
from ..calibration import pose_locals, yaw_matrix
from . import emulate

# --- the body and the straps: synthesis again, at the moved point ------------------------------


def synth(record, offsets=None, scale=1.0):
    """A clip from a rig record (``record``: world [T, B, 4, 4], fps, sensor_bone, offsets [N, 4, 4],
    joint_bone, mapped, rest_rot, rest_head, drop_leading, sites, source) through the fast synthesis
    (model/synthesis/synthesis.synthesize), with ``offsets`` replacing the sensors' bone-space
    offsets and the whole skeleton scaled by ``scale`` about the origin (bone lengths, sensor
    offsets, motion: accelerations scale with it, rotations do not)."""
    from ....model.synthesis import synthesis
    world = record["world"].to(torch.float64)
    off = (record["offsets"] if offsets is None else offsets).to(torch.float64)
    head = record["rest_head"].to(torch.float64)
    if scale != 1.0:
        world = world.clone()
        world[..., :3, 3] *= scale
        off = off.clone()
        off[..., :3, 3] *= scale
        head = head * scale
    clip = synthesis.synthesize(world, record["fps"], record["sensor_bone"], off, record["joint_bone"],
                                record["mapped"], record["rest_rot"], head, record["drop_leading"])
    clip.update(sites=list(record["sites"]), source=dict(record["source"]))
    return clip


def segment_axes(record):
    """Per sensor, its segment's direction [N, 3] (unit) in the sensor's own frame: towards the
    child joint in the rig's reference pose, or the canonical leaf direction (head, hands), as
    model/synthesis/placement.py places it."""
    rt = retarget.Retarget(record["rest_rot"].to(torch.float64), record["rest_head"].to(torch.float64),
                           record["mapped"])
    head = record["rest_head"].to(torch.float64)
    out = []
    for site in record["sites"]:
        j = skeleton.INDEX[skeleton.SITE_SEGMENT[site]]
        child = skeleton.SEGMENT_CHILD.get(skeleton.JOINTS[j])
        c = skeleton.INDEX[child] if child else None
        d = None
        if c is not None and record["mapped"][c]:
            d = rt.C[j].T @ (head[c] - head[j])      # the sensor's frame is C_j at the reference
        if d is None or float(d.norm()) < 1e-4:      # a leaf, or a child at the joint (a zero-length bone)
            d = canonical_direction(j)
        out.append(d / d.norm())
    return torch.stack(out)


def canonical_direction(j):
    """The canonical T-pose direction [3] of joint j's segment (towards its child, or the leaf table)."""
    child = skeleton.SEGMENT_CHILD.get(skeleton.JOINTS[j])
    if child is not None:
        d = torch.tensor(skeleton.OFFSETS[skeleton.INDEX[child]], dtype=torch.float64)
    else:
        d = torch.tensor(skeleton.LEAF_DIRECTIONS.get(skeleton.JOINTS[j], (0.0, 0.0, 1.0)), dtype=torch.float64)
    return d / d.norm()


def moved_along(record, metres):
    """Offsets [N, 4, 4] with every sensor ``metres`` further along its segment (towards the child
    joint; negative: towards the joint), its orientation unchanged."""
    off = record["offsets"].to(torch.float64).clone()
    axes = segment_axes(record)
    for k in range(off.shape[0]):
        off[k, :3, 3] += off[k, :3, :3] @ (metres * axes[k])
    return off


def turned_about_limb(record, degrees):
    """(offsets [N, 4, 4], mount R_BS [N, 3, 3]): every sensor strapped ``degrees`` further round its
    limb. Its point on the skin turns about the segment's axis (the axis through the bone, the
    sensor's outward offset skeleton.SITE_OUTWARD turned), and the physical sensor frame turns
    with it: the virtual sensor B at the new point keeps the segment's frame (what the model was
    trained on), the device's frame is B turned by R_BS about the axis (what calibration absorbs)."""
    off = record["offsets"].to(torch.float64).clone()
    axes = segment_axes(record)
    mounts = []
    for k, site in enumerate(record["sites"]):
        along, out_dist = skeleton.SITE_PLACEMENT[site]
        o = out_dist * torch.tensor(skeleton.SITE_OUTWARD[site], dtype=torch.float64)   # sensor frame
        o = o - (o @ axes[k]) * axes[k]                                                 # off the axis
        turn = matrix_from_axis_angle(axes[k] * math.radians(degrees))
        off[k, :3, 3] += off[k, :3, :3] @ (turn @ o - o)
        mounts.append(turn)
    return off, torch.stack(mounts)


# --- the readings ------------------------------------------------------------------------------


@dataclass
class Stream:
    """What six sensors report, row by row: ``time`` [T, N] arrival (s from the stream's start),
    ``quat`` [T, N, 4] w-first S->I, ``acc`` [T, N, 3] specific force in S (m/s²), ``gyro`` [T, N, 3]
    rad/s in S, ``present`` [T, N] False where the sample never arrives, ``clip_time`` [T, N] the
    clip's time (s) each sample reads, or -1 for a calibration hold's samples, ``device`` [T, N] the
    sensor's own sample clock (s: what its timestamps would say)."""
    time: torch.Tensor
    quat: torch.Tensor
    acc: torch.Tensor
    gyro: torch.Tensor
    present: torch.Tensor
    clip_time: torch.Tensor
    device: torch.Tensor

    @property
    def rows(self):
        return self.time.shape[0]

    def cat(self, other, gap=None):
        """This stream, then ``other`` starting one period (or ``gap`` s) after this one's last row."""
        period = float(self.time[1, 0] - self.time[0, 0]) if self.rows > 1 else 1.0 / RATE
        shift = float(self.time[-1].max()) + (period if gap is None else gap) - float(other.time[0].min())
        dev = float(self.device[-1].max()) + (period if gap is None else gap) - float(other.device[0].min())
        return Stream(torch.cat((self.time, other.time + shift)), torch.cat((self.quat, other.quat)),
                      torch.cat((self.acc, other.acc)), torch.cat((self.gyro, other.gyro)),
                      torch.cat((self.present, other.present)), torch.cat((self.clip_time, other.clip_time)),
                      torch.cat((self.device, other.device + dev)))


def clip_stream(imu, mount=None, heading=None, rate=RATE, clip_time=None):
    """A Stream of a clip's IMU tensor [T, N, 15] (R_MB, a_M, ω_B), one row per frame at ``rate``."""
    imu = imu.to(torch.float64)
    t, n = imu.shape[:2]
    q, a, w = emulate.reading_tensors(imu[..., :9].reshape(t, n, 3, 3), imu[..., 9:12], imu[..., 12:15], mount, heading)
    times = (torch.arange(t, dtype=torch.float64) / rate)[:, None].expand(t, n).clone()
    ct = times[:, 0] if clip_time is None else clip_time.to(torch.float64)
    return Stream(times, q, a, w, torch.ones(t, n, dtype=torch.bool), ct[:, None].expand(t, n).clone(), times.clone())


# The calibration pose actually held, as canonical local changes from the pose believed. In the
# canonical T-pose frame (left +X, facing -Y, up +Z): an arm down by a turn of its shoulder about
# the forward axis (N-pose's own turn, calibration.pose_locals), a forward lean as the pelvis
# tilting forward about +X with the hips turned back (the legs stay upright), feet apart as each
# hip turned outwards about the forward axis.
def held_pose_locals(pose="tpose", arms_down_deg=0.0, lean_deg=0.0, feet_apart_deg=0.0):
    """Canonical local rotations [J, 3, 3] of the pose a wearer really holds for ``pose``."""
    local = pose_locals(pose).clone()

    def rot(axis, deg):
        return matrix_from_axis_angle(torch.tensor(axis, dtype=torch.float64) * math.radians(deg))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        j = skeleton.INDEX[f"{side}_shoulder"]
        local[j] = rot((0.0, 1.0, 0.0), sign * arms_down_deg) @ local[j]
        h = skeleton.INDEX[f"{side}_hip"]
        local[h] = rot((0.0, 1.0, 0.0), -sign * feet_apart_deg) @ rot((1.0, 0.0, 0.0), -lean_deg) @ local[h]
    p = skeleton.INDEX["pelvis"]
    local[p] = rot((1.0, 0.0, 0.0), lean_deg) @ local[p]
    return local


def pose_targets(sites, local):
    """R_MB [N, 3, 3] of each site's segment in a pose given by its canonical locals [J, 3, 3]."""
    glob = retarget.to_global(local)
    return torch.stack([glob[skeleton.INDEX[skeleton.SITE_SEGMENT[s]]] for s in sites])


def hold_stream(sites, seconds, local=None, mount=None, heading=None, rate=RATE):
    """``seconds`` of the sensors at rest in a pose (canonical locals ``local``, default the T-pose)."""
    local = pose_locals("tpose") if local is None else local
    rows, n = max(1, int(round(seconds * rate))), len(sites)
    rot = pose_targets(sites, local).expand(rows, n, 3, 3)
    zero = torch.zeros(rows, n, 3, dtype=torch.float64)
    q, a, w = emulate.reading_tensors(rot, zero, zero, mount, heading)
    times = (torch.arange(rows, dtype=torch.float64) / rate)[:, None].expand(rows, n).clone()
    return Stream(times, q, a, w, torch.ones(rows, n, dtype=torch.bool),
                  torch.full((rows, n), -1.0, dtype=torch.float64), times.clone())


def drift(stream, deg_per_min, signs=None):
    """6-axis fusion's heading drift: each sensor's reported orientation turned about the inertial
    vertical by ``signs[s] · deg_per_min`` per minute of its own clock (from power-on, the stream's
    start): R_IS -> Rz(δ_s(t)) R_IS. Its accelerometer and gyro read in the sensor frame and do not
    drift. signs default to +1, -1, +1, ... (neighbouring sites drift apart)."""
    n = stream.quat.shape[1]
    signs = torch.tensor([1.0 if k % 2 == 0 else -1.0 for k in range(n)] if signs is None else signs,
                         dtype=torch.float64)
    angle = torch.deg2rad(stream.device * deg_per_min / 60.0) * signs      # [T, N]
    r = yaw_matrix(angle) @ quat_to_matrix(stream.quat)
    return replace(stream, quat=matrix_to_quat(r))


def acc_scale(stream, factor):
    """An accelerometer whose scale is off: every axis reads ``factor`` times the specific force."""
    return replace(stream, acc=stream.acc * factor)


def gyro_bias(stream, rad_s, seed=0):
    """A constant gyro bias of norm ``rad_s`` per sensor, in a random direction of its frame."""
    g = torch.Generator().manual_seed(seed)
    d = torch.nn.functional.normalize(torch.randn(stream.gyro.shape[1], 3, generator=g, dtype=torch.float64), dim=-1)
    return replace(stream, gyro=stream.gyro + rad_s * d)


def lose(stream, sensor, start, seconds):
    """Sensor ``sensor``'s samples never arrive for ``seconds`` from clip time ``start`` (a battery,
    a cable, a radio): those rows' ``present`` is False."""
    ct = stream.clip_time[:, sensor]
    present = stream.present.clone()
    present[(ct >= start) & (ct < start + seconds), sensor] = False
    return replace(stream, present=present)


def at_rate(stream, rate, jitter_ms=2.0, seed=0):
    """The same motion sampled at ``rate`` Hz by each sensor's own clock (started at a random phase
    within one period), each sample arriving 0..2·jitter_ms later (USB and host scheduling,
    uniform; per sensor the arrivals stay in order): quaternions slerped, specific force and rate
    interpolated linearly from the 60 Hz rows. Rows of a hold (clip_time -1) stay a hold."""
    g = torch.Generator().manual_seed(seed)
    t60 = stream.device[:, 0].contiguous()
    n = stream.quat.shape[1]
    span = float(t60[-1] - t60[0])
    count = int(math.floor(span * rate)) + 1
    phase = torch.rand(n, generator=g, dtype=torch.float64) / rate
    dev = (torch.arange(count, dtype=torch.float64)[:, None] / rate + phase).clamp(max=span) + t60[0]   # [T', N]
    i0 = (torch.searchsorted(t60, dev.reshape(-1)).reshape(dev.shape) - 1).clamp(0, stream.rows - 2)
    w = ((dev - t60[i0]) / (t60[i0 + 1] - t60[i0]).clamp(min=1e-9)).clamp(0, 1).unsqueeze(-1)
    cols = torch.arange(n)[None, :].expand_as(i0)
    q0, q1 = stream.quat[i0, cols], stream.quat[i0 + 1, cols]
    quat = slerp(q0, q1, w)
    acc = stream.acc[i0, cols] * (1 - w) + stream.acc[i0 + 1, cols] * w
    gyro = stream.gyro[i0, cols] * (1 - w) + stream.gyro[i0 + 1, cols] * w
    late = torch.rand(count, n, generator=g, dtype=torch.float64) * 2 * jitter_ms * 1e-3
    arrival = torch.cummax(dev + late, dim=0).values
    ct0, ct1 = stream.clip_time[i0, cols], stream.clip_time[i0 + 1, cols]
    ct = torch.where((ct0 < 0) | (ct1 < 0), torch.full_like(ct0, -1.0), ct0 + (ct1 - ct0) * w[..., 0])
    present = stream.present[i0, cols] & stream.present[i0 + 1, cols]
    return Stream(arrival, quat, acc, gyro, present, ct, dev)


def to_rate(stream, rate=RATE):
    """A host-side resampler, for comparison with the ticks' own rate handling: each sensor's
    samples (at any rate, jittered arrivals) interpolated at ``rate`` Hz on its device clock, each
    row delivered on the host's own 60 Hz clock once the sample after it is surely in (the grid time
    plus the source's longest sample interval and its largest arrival delay)."""
    first, last = float(stream.device[0].max()), float(stream.device[-1].min())   # every sensor has begun
    count = int(math.floor((last - first) * rate)) + 1
    n = stream.quat.shape[1]
    grid = torch.arange(count, dtype=torch.float64) / rate + first
    out_q, out_a, out_w, out_t, out_p, out_c = [], [], [], [], [], []
    for s in range(n):
        dev = stream.device[:, s].contiguous()
        i1 = torch.searchsorted(dev, grid).clamp(1, stream.rows - 1)
        i0 = i1 - 1
        w = ((grid - dev[i0]) / (dev[i1] - dev[i0]).clamp(min=1e-9)).clamp(0, 1).unsqueeze(-1)
        out_q.append(slerp(stream.quat[i0, s], stream.quat[i1, s], w))
        out_a.append(stream.acc[i0, s] * (1 - w) + stream.acc[i1, s] * w)
        out_w.append(stream.gyro[i0, s] * (1 - w) + stream.gyro[i1, s] * w)
        delay = float((dev[1:] - dev[:-1]).max()) + float((stream.time[:, s] - dev).max())
        out_t.append(grid + delay)
        out_p.append(stream.present[i0, s] & stream.present[i1, s])
        c0, c1 = stream.clip_time[i0, s], stream.clip_time[i1, s]
        out_c.append(torch.where((c0 < 0) | (c1 < 0), torch.full_like(c0, -1.0), c0 + (c1 - c0) * w[:, 0]))
    return Stream(torch.cummax(torch.stack(out_t, 1), dim=0).values, torch.stack(out_q, 1), torch.stack(out_a, 1),
                  torch.stack(out_w, 1), torch.stack(out_p, 1), torch.stack(out_c, 1),
                  grid[:, None].expand(count, n).clone())


def turned_world(imu, rotations, yaw):
    """A clip turned about the vertical by ``yaw`` (rad): its IMU [T, N, 15] (R_MB and a_M turned, ω_B
    in the sensor frame unchanged) and its canonical local rotations [T, J, 3, 3] (the pelvis's
    global turned). Clips played back to back are turned so each starts facing where the one before
    ended."""
    y = yaw_matrix(torch.tensor(float(yaw), dtype=torch.float64))
    imu = imu.to(torch.float64).clone()
    t, n = imu.shape[:2]
    imu[..., :9] = (y @ imu[..., :9].reshape(t, n, 3, 3)).reshape(t, n, 9)
    imu[..., 9:12] = (y @ imu[..., 9:12].unsqueeze(-1)).squeeze(-1)
    rot = rotations.to(torch.float64).clone()
    rot[:, 0] = y @ rot[:, 0]
    return imu, rot

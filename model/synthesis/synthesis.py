"""From sampled bone transforms to a training clip: IMU features + ground truth.

Inputs are world transforms already sampled by Blender (reference path) or by
`fk.armature_pose` (fast path); both meet here, so both give the same clip.
"""
import torch

from ..base import dataset, retarget, skeleton
from ..base.errors import DualPoseError
from ..root import contacts
from . import imu, resample

JUMP = 0.3   # m in one frame: no body part moves that far between two frames of a capture
MIN_FRAMES = 3   # frames of a clip at 60 Hz: the resampled frames less the first and last (no IMU reading)


def frames_at_rate(n, fps):
    """How many 60 Hz frames ``n`` frames at ``fps`` resample to (resample's own count, by running it)."""
    eye = torch.eye(3, dtype=torch.float64).expand(n, 1, 3, 3)
    return resample.resample(eye, torch.zeros(n, 1, 3, dtype=torch.float64), fps)[1].shape[0]


def check_length(n, fps, name):
    """Refuse, before any work, ``n`` frames at ``fps`` that make a clip shorter than MIN_FRAMES
    at 60 Hz (5 frames at 120 fps resample to 3, a 1-frame clip). ``name`` is the file's."""
    at_rate = frames_at_rate(n, fps) if n > 0 else 0
    if at_rate - 2 >= MIN_FRAMES:
        return at_rate
    need = next(m for m in range(max(n, 1), 100 * (int(fps) + 60)) if frames_at_rate(m, fps) - 2 >= MIN_FRAMES)
    raise DualPoseError(f"{name}: {n} frames at {fps:.4g} fps make a {max(at_rate - 2, 0)}-frame clip at 60 Hz "
                        f"(the first and last have no IMU reading); IMU synthesis needs at least {MIN_FRAMES}: "
                        f"give it {need} frames or more")


def leading_reference_frames(world, limit=10):
    """How many leading frames of world [T, B, 4, 4] are a reference pose, not motion.

    cgspeed files open with a T-pose frame; Daz-friendly files with a reference
    pose that blends into the motion over a few frames. Both show as
    frame-to-frame changes far above the clip's typical change. Some (CMU 09_10) hold the
    reference for several frames, then jump metres to where the motion starts: every frame
    before such a jump within the first ``limit`` is dropped too (a jump would read as a
    hundred m/s of root velocity and a spike of acceleration).
    """
    if world.shape[0] < 8:
        return 0

    def above(d, floor):
        typical = d[limit:limit + 120].median() if d.shape[0] > limit + 8 else d.median()
        return d > max(3 * float(typical), floor)

    turn = above((world[1:, :, :3, :3] - world[:-1, :, :3, :3]).flatten(2).norm(dim=-1).amax(-1), 0.15)
    jump = above((world[1:, :, :3, 3] - world[:-1, :, :3, 3]).norm(dim=-1).amax(-1), JUMP)
    count = 0
    while count < min(limit, turn.shape[0]) and turn[count]:
        count += 1
    jumps = [k for k in range(min(limit, jump.shape[0])) if jump[k]]
    return max(count, jumps[-1] + 1) if jumps else count


def unscaled(world):
    """World transforms [..., 4, 4] with the scale taken out of their rotation blocks (each column
    made unit length): an armature object scaled 0.01 (an FBX rig in centimetres) or a scaled bone
    keeps its rotations, and its positions stay in metres."""
    norms = world[..., :3, :3].norm(dim=-2, keepdim=True)
    if norms.numel() == 0 or float((norms - 1).abs().amax()) < 1e-5:   # unscaled rigs stay bit for bit as they were
        return world
    world = world.clone()
    world[..., :3, :3] = world[..., :3, :3] / norms.clamp_min(1e-12)
    return world


def absent_joint_positions(j_pos, glob, mapped):
    """j_pos [T, J, 3] with each joint the rig lacks (toes on Daz-friendly rigs) put where the
    canonical skeleton puts it: its parent's position plus the canonical offset, turned by the
    parent's global rotation (as fk.canonical_fk). Never the pelvis stand-in the sampler gave."""
    if all(mapped):
        return j_pos
    from ..base import fk
    offsets = fk.canonical_offsets(j_pos.dtype)
    j_pos = j_pos.clone()
    for j in range(1, len(skeleton.PARENTS)):   # parents first
        if not mapped[j]:
            par = skeleton.PARENTS[j]
            j_pos[:, j] = j_pos[:, par] + (glob[:, par] @ offsets[j].unsqueeze(-1)).squeeze(-1)
    return j_pos


def synthesize(bone_world, fps, sensor_bone, sensor_offset, joint_bone, mapped, rest_rot, rest_head,
               drop_leading=None, recipe=None):
    """bone_world [T, B, 4, 4] world transforms (metres) of the bones used;
    sensor_bone [N] and joint_bone [J] index into B; sensor_offset [N, 4, 4]
    in bone space; mapped/rest_rot/rest_head describe the canonical joints (retarget.Retarget).
    drop_leading: frames to drop, or None to detect leading reference frames.
    recipe: the IMU synthesis recipe (imu.RECIPE by default, imu.PAPER for Eq. 1 as printed).
    """
    bone_world = bone_world.to(torch.float64)
    if drop_leading is None:
        drop_leading = leading_reference_frames(unscaled(bone_world))
    bone_world = bone_world[int(drop_leading):]
    dropped = f" after its {int(drop_leading)} reference frames" if drop_leading else ""
    if bone_world.shape[0] < 3:
        raise DualPoseError(f"the clip has {bone_world.shape[0]} frames{dropped}; IMU synthesis needs at least 3")
    if not torch.isfinite(bone_world).all():
        raise ValueError("the animation evaluates to NaN or inf; fix those F-curve keys first")
    sensors = bone_world[:, sensor_bone] @ sensor_offset.to(torch.float64)
    s_rot, s_pos = resample.resample(sensors[..., :3, :3], sensors[..., :3, 3], fps)
    joints = unscaled(bone_world[:, joint_bone])   # the sensors' offsets were taken on the scaled bones
    j_rot, j_pos = resample.resample(joints[..., :3, :3], joints[..., :3, 3], fps)
    if s_rot.shape[0] - 2 < MIN_FRAMES:   # the same rule as check_length, after the reference frames
        clip = max(s_rot.shape[0] - 2, 0)
        raise DualPoseError(f"the clip has {bone_world.shape[0]} frames{dropped} at {fps:.4g} fps, a {clip}-frame "
                            f"clip at 60 Hz; IMU synthesis needs at least {MIN_FRAMES}")
    feats = imu.features(s_rot, s_pos, resample.RATE, recipe)
    rt = retarget.Retarget(rest_rot.to(torch.float64), rest_head.to(torch.float64), mapped)
    glob = rt.global_rotations(j_rot)
    j_pos = absent_joint_positions(j_pos, glob, mapped)
    root = torch.zeros(glob.shape[0], 4, 4, dtype=torch.float64)
    root[:, :3, :3] = glob[:, 0]
    root[:, :3, 3] = j_pos[:, 0]
    root[:, 3, 3] = 1
    contact = contacts.contact_labels(j_pos, resample.RATE, mapped, glob)          # root-motion labels (issue 12)
    velocity = contacts.root_velocity(j_pos[:, 0], glob[:, 0], resample.RATE)
    return {
        "contact": imu.interior(contact).float(),
        "root_velocity": imu.interior(velocity).float(),
        "imu": feats.float(),
        "joints": imu.interior(j_pos).float(),
        "rotations": imu.interior(retarget.to_local(glob)).float(),
        "root": imu.interior(root).float(),
        "fps": int(resample.RATE),
        "dropped_frames": int(drop_leading),
        "format_version": dataset.FORMAT_VERSION,
    }

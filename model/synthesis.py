"""From sampled bone transforms to a training clip: IMU features + ground truth.

Inputs are world transforms already sampled by Blender (reference path) or by
`fk.armature_pose` (fast path); both meet here, so both give the same clip.
"""
import torch

from . import imu, resample, retarget

FORMAT_VERSION = 1


def reference_frame_jump(rot):
    """True when frame 0 is a reference pose (a T-pose frame cgspeed/Daz files
    put first): its change to frame 1 dwarfs the typical frame-to-frame change."""
    if rot.shape[0] < 8:
        return False
    d = (rot[1:] - rot[:-1]).flatten(2).norm(dim=-1).amax(-1)
    typical = d[1:min(60, d.shape[0])].median()
    return bool(d[0] > 8 * typical.clamp(min=1e-3) and d[0] > 0.15)


def synthesize(bone_world, fps, sensor_bone, sensor_offset, joint_bone, mapped, rest_rot, rest_head,
               drop_first=None):
    """bone_world [T, B, 4, 4] world transforms (metres) of the bones used;
    sensor_bone [N] and joint_bone [J] index into B; sensor_offset [N, 4, 4]
    in bone space; mapped/rest_rot/rest_head describe the canonical joints.
    drop_first: True/False, or None to detect a reference first frame.
    """
    bone_world = bone_world.to(torch.float64)
    if drop_first is None:
        drop_first = reference_frame_jump(bone_world[:, :, :3, :3])
    if drop_first:
        bone_world = bone_world[1:]
    if bone_world.shape[0] < 3:
        raise ValueError(f"the clip has {bone_world.shape[0]} frames; IMU synthesis needs at least 3")
    if not torch.isfinite(bone_world).all():
        raise ValueError("the animation evaluates to NaN or inf; fix those F-curve keys first")
    sensors = bone_world[:, sensor_bone] @ sensor_offset.to(torch.float64)
    s_rot, s_pos = resample.resample(sensors[..., :3, :3], sensors[..., :3, 3], fps)
    joints = bone_world[:, joint_bone]
    j_rot, j_pos = resample.resample(joints[..., :3, :3], joints[..., :3, 3], fps)
    if s_rot.shape[0] < 3:
        raise ValueError("the clip is shorter than 3 frames at 60 Hz; IMU synthesis needs at least 3")
    feats = imu.features(s_rot, s_pos, resample.RATE)
    rt = retarget.Retarget(rest_rot.to(torch.float64), rest_head.to(torch.float64), mapped)
    glob = rt.global_rotations(j_rot)
    root = torch.zeros(glob.shape[0], 4, 4, dtype=torch.float64)
    root[:, :3, :3] = glob[:, 0]
    root[:, :3, 3] = j_pos[:, 0]
    root[:, 3, 3] = 1
    return {
        "imu": feats.float(),
        "joints": imu.interior(j_pos).float(),
        "rotations": imu.interior(retarget.to_local(glob)).float(),
        "root": imu.interior(root).float(),
        "fps": int(resample.RATE),
        "dropped_first_frame": bool(drop_first),
        "format_version": FORMAT_VERSION,
    }

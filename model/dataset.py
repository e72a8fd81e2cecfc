"""The dataset file format (docs/dataset.md): ONE format version, ONE key list and the named
feature slices of an IMU frame, used everywhere instead of literal 9:12 / 12:15."""
import pathlib
import re

import torch

from .errors import DualPoseError

FORMAT_VERSION = 2   # 2: contact and root_velocity labels (root translation)
KEYS = ("imu", "sites", "fps", "joints", "rotations", "root", "contact", "root_velocity", "source",
        "format_version")

# One IMU frame is [N, 15]: a row-major 3x3 world-from-sensor rotation, then acceleration
# (m/s², world, gravity-free), then angular velocity (rad/s, world).
ROT, ACC, GYRO = slice(0, 9), slice(9, 12), slice(12, 15)
FEATURES = 15


def split(imu):
    """(rotations [..., 3, 3], acceleration [..., 3], angular velocity [..., 3]) of IMU frames."""
    return imu[..., ROT].reshape(*imu.shape[:-1], 3, 3), imu[..., ACC], imu[..., GYRO]


def join(rot, acc, gyro):
    """The inverse of ``split``."""
    return torch.cat([rot.flatten(-2), acc, gyro], dim=-1)


def licence_tag(path):
    """The terms a clip's motion comes under: Bandai's set is non-commercial, HDM05 share-alike."""
    path = str(path).lower()
    if "bandai" in path:
        return "CC-BY-NC"
    return "CC-BY-SA" if "hdm05" in path or pathlib.Path(path).name.startswith("hdm_") else "CMU"


def clip_name(source):
    stem = pathlib.Path(source.get("file") or source.get("action") or "clip").stem
    parent = pathlib.Path(source.get("file", "")).parent.name
    name = f"{parent}__{stem}" if parent else stem
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def unique_names(sources):
    """clip_name of each source, made unique within one run ('a b.bvh' and 'a_b.bvh' both give a_b:
    the second becomes a_b-2), so that no clip overwrites another."""
    seen, out = set(), []
    for source in sources:
        base = name = clip_name(source)
        k = 1
        while name.lower() in seen:
            k += 1
            name = f"{base}-{k}"
        seen.add(name.lower())
        out.append(name)
    return out


def save_clip(clip, out_dir, name=None):
    """Write the clip as OUT/NAME.pt (default name: clip_name), whole or not at all."""
    from . import files
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name or clip_name(clip['source'])}.pt"
    return files.save_torch({k: clip[k] for k in KEYS}, path)


def load_clip(path):
    try:
        clip = torch.load(path, weights_only=True)
    except Exception as exc:
        raise DualPoseError(f"{path}: not a DualPose dataset file ({type(exc).__name__}); "
                            "make it with `dualpose synth`") from None
    if not isinstance(clip, dict) or clip.get("format_version") != FORMAT_VERSION:
        found = clip.get("format_version") if isinstance(clip, dict) else "?"
        why = " (it has no contact / root-velocity labels)" if found == 1 else ""
        raise DualPoseError(f"{path}: dataset format_version {found}{why}, this DualPose reads "
                            f"{FORMAT_VERSION}: re-run `dualpose synth` on its source to make it again")
    return clip

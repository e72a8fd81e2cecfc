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


def split(imu):
    """(rotations [..., 3, 3], acceleration [..., 3], angular velocity [..., 3]) of IMU frames."""
    return imu[..., ROT].reshape(*imu.shape[:-1], 3, 3), imu[..., ACC], imu[..., GYRO]


def join(rot, acc, gyro):
    """The inverse of ``split``."""
    return torch.cat([rot.flatten(-2), acc, gyro], dim=-1)


# What each licence asks a product to say (checkpoint meta "attribution", README, docs).
ATTRIBUTION = {
    "CMU": "The data used in this project was obtained from mocap.cs.cmu.edu. The database was created "
           "with funding from NSF EIA-0196217.",
    "CC-BY-SA": "The data used in this project was obtained from HDM05 (M. Müller, T. Röder, M. Clausen, "
                "B. Eberhardt, B. Krüger, A. Weber: Documentation Mocap Database HDM05, Universität Bonn, "
                "CG-2007-2, 2007), under CC BY-SA 3.0.",
    "CC-BY": "Motion capture data: ACCAD Open Motion Project, The Ohio State University, CC BY 3.0.",
    "CC-BY-NC": "Bandai Namco Research Motion Dataset, (c) 2022 Bandai Namco Research Inc., CC BY-NC 4.0 "
                "(non-commercial only).",
}


def licence_tag(path):
    """The terms a clip's motion comes under: Bandai's set is non-commercial, HDM05 share-alike,
    ACCAD's Open Motion Project (files named by performer, Male2_A1_Stand.bvh) attribution only."""
    path = str(path).lower()
    name = pathlib.Path(path).name
    if "bandai" in path:
        return "CC-BY-NC"
    if "hdm05" in path or name.startswith("hdm_"):
        return "CC-BY-SA"
    return "CC-BY" if "accad" in path or re.match(r"(fe)?male\d+_", name) else "CMU"


NAME_BYTES = 249   # 255 bytes a file name may take, less ".pt" and a "-99" suffix (unique_names)


def _safe(name):
    """Letters of any script, digits, '_', '.', '-' kept ("走る" stays "走る"); anything else '_'."""
    return re.sub(r"[^\w.-]+", "_", name)


def clip_name(source):
    """FOLDER__STEM of the source file, or STEM alone (then a shortened one) where that would be
    longer than a file name may be: a long input name is a valid input."""
    stem = pathlib.Path(source.get("file") or source.get("action") or "clip").stem
    parent = pathlib.Path(source.get("file", "")).parent.name
    name = _safe(f"{parent}__{stem}" if parent else stem)
    if len(name.encode()) > NAME_BYTES:
        name = _safe(stem)
    if len(name.encode()) > NAME_BYTES:
        import hashlib
        tag = hashlib.sha1(name.encode()).hexdigest()[:8]
        name = name.encode()[:NAME_BYTES - 9].decode(errors="ignore") + "-" + tag
    return name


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


def kind_of_file(obj):
    """What a loaded DualPose file is, from its keys: "clip", "a model checkpoint", "a take", or
    None when it is none of them (each loader then names its own problem)."""
    if not isinstance(obj, dict):
        return None
    if obj.get("kind") == "dualpose-checkpoint" or {"state_dict", "config"} <= obj.keys():
        return "a model checkpoint"
    if {"raw", "imu", "sites"} <= obj.keys():
        return "a take"
    if {"imu", "joints", "rotations"} <= obj.keys():
        return "clip"
    return None


def load_clip(path):
    try:
        clip = torch.load(path, weights_only=True)
    except Exception as exc:
        raise DualPoseError(f"{path}: not a DualPose dataset file ({type(exc).__name__}); "
                            "make it with `dualpose synth`") from None
    what = kind_of_file(clip)
    if what != "clip" and what is not None:
        raise DualPoseError(f"{path} is {what}, not a dataset clip: move it out of the --data folder"
                            + (" (a model goes to --model)" if what.endswith("checkpoint") else ""))
    if not isinstance(clip, dict) or clip.get("format_version") != FORMAT_VERSION:
        found = clip.get("format_version") if isinstance(clip, dict) else "?"
        why = " (it has no contact / root-velocity labels)" if found == 1 else ""
        raise DualPoseError(f"{path}: dataset format_version {found}{why}, this DualPose reads "
                            f"{FORMAT_VERSION}: re-run `dualpose synth` on its source to make it again")
    return clip

"""Importing mocap files into the scene, in metres."""
import pathlib

import bpy

from ...model.errors import DualPoseError

CMU_UNIT = 0.056444   # cgspeed BVH: 1 unit = 1/0.45 inch


def bvh_unit(path):
    """Metres per BVH unit: cgspeed CMU rigs use ASF units, the rest are cm."""
    with open(path, errors="replace") as f:
        head = f.read(4096)
    if "LHipJoint" in head or "lhipjoint" in head:
        return CMU_UNIT
    return 0.01


def check_bvh(path):
    path = pathlib.Path(path)
    if not path.is_file():
        raise DualPoseError(f"file not found: {path}")
    with open(path, errors="replace") as f:
        text = f.read()
    if not text.lstrip().startswith("HIERARCHY") or "MOTION" not in text:
        raise DualPoseError(f"{path.name} is not a BVH file (no HIERARCHY/MOTION sections): "
                            "export it again as BVH")
    motion = text.split("MOTION", 1)[1].split("\n")
    header = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in motion[:4] if ":" in ln)}
    try:
        frames, frame_time = int(header["Frames"]), float(header["Frame Time"])
    except (KeyError, ValueError):
        raise DualPoseError(f"{path.name}: broken MOTION header (Frames / Frame Time)") from None
    if frames < 3 or frame_time <= 0:
        raise DualPoseError(f"{path.name}: {frames} frames at {frame_time} s; IMU synthesis needs at least 3")
    return path, 1.0 / frame_time


def import_bvh(path, scene=None):
    """Import a BVH scaled to metres; returns (armature, source fps)."""
    path, fps = check_bvh(path)
    before = set(bpy.data.objects)
    try:
        bpy.ops.import_anim.bvh(filepath=str(path), global_scale=bvh_unit(path), rotate_mode="NATIVE",
                                update_scene_fps=False, update_scene_duration=False)
    except RuntimeError as exc:
        raise DualPoseError(f"{path.name}: Blender's BVH importer failed: {str(exc).strip().splitlines()[-1]}") \
            from None
    new = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
    if not new:
        raise DualPoseError(f"{path.name}: the BVH import made no armature")
    return new[0], fps

"""Importing mocap files (BVH, and ASF/AMC through BVH) into the scene, in metres."""
import math
import pathlib
import tempfile

import bpy

from ...model.base.errors import DualPoseError
from ..core import asfamc, units


def bvh_unit(path):
    """(unit name, metres per unit) of a BVH file, from its rest skeleton's size
    (core/units.py): cgspeed's CMU units, cm, m (Blender's own exporter), mm or inches."""
    path = pathlib.Path(path)
    with open(path, errors="replace") as f:
        hierarchy = f.read().split("MOTION", 1)[0]
    parents, offsets = bvh_skeleton(hierarchy)
    return units.choose(units.span(parents, offsets), path.name,
                        cgspeed="LHipJoint" in hierarchy or "lhipjoint" in hierarchy)


def bvh_skeleton(hierarchy):
    """(parents, offsets) of every joint and End Site of a BVH HIERARCHY section."""
    parents, offsets, stack = [], [], []   # stack: the joint index of each open block
    tokens = hierarchy.split()
    for i, tok in enumerate(tokens):
        if tok == "{":
            stack.append(len(offsets))
        elif tok == "}" and stack:
            stack.pop()
        elif tok == "OFFSET":
            try:
                offsets.append(tuple(float(v) for v in tokens[i + 1:i + 4]))
            except ValueError:
                raise DualPoseError(f"broken HIERARCHY: OFFSET {' '.join(tokens[i + 1:i + 4])}") from None
            parents.append(stack[-2] if len(stack) > 1 else -1)
    return parents, offsets


def check_bvh(path):
    path = pathlib.Path(path)
    if path.is_dir():
        raise DualPoseError(f"{path} is a folder, not a BVH file: give the files in it ({path}/*.bvh)")
    if not path.is_file():
        raise DualPoseError(f"file not found: {path}")
    with open(path, errors="replace") as f:
        text = f.read()
    if text.startswith("\ufeff"):   # Blender's importer reads the mark as part of the first word
        raise DualPoseError(f"{path.name} starts with a UTF-8 byte-order mark, which Blender's BVH importer "
                            "cannot read: save it as UTF-8 without a BOM (or plain ASCII)")
    if not text.lstrip().startswith("HIERARCHY") or "MOTION" not in text:
        raise DualPoseError(f"{path.name} is not a BVH file (no HIERARCHY/MOTION sections): "
                            "export it again as BVH")
    motion = text.split("MOTION", 1)[1].split("\n")
    header = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in motion[:4] if ":" in ln)}
    try:
        frames, frame_time = int(header["Frames"]), float(header["Frame Time"])
    except (KeyError, ValueError):
        raise DualPoseError(f"{path.name}: broken MOTION header (Frames / Frame Time)") from None
    if frame_time <= 0 or not math.isfinite(frame_time):
        raise DualPoseError(f"{path.name}: Frame Time is {header['Frame Time']} s; it must be the positive "
                            "seconds per frame (0.0083333 at 120 fps): fix the MOTION header")
    if frames < 3:
        raise DualPoseError(f"{path.name}: {frames} frames; IMU synthesis needs at least 3")
    check_motion(path, text, frames)
    return path, 1.0 / frame_time


BVH_LIMIT = 1e5   # |value| of any channel: degrees, or positions in the file's units (cm: 1 km)


def _channels(hierarchy):
    """(joint, channel name) of each MOTION column, in file order."""
    columns, joint = [], None
    tokens = hierarchy.split()
    for i, tok in enumerate(tokens):
        if tok in ("ROOT", "JOINT") and i + 1 < len(tokens):
            joint = tokens[i + 1]
        elif tok == "End":
            joint = None
        elif tok == "CHANNELS" and i + 1 < len(tokens):
            try:
                n = int(tokens[i + 1])
            except ValueError:
                raise DualPoseError("broken HIERARCHY: CHANNELS without a count") from None
            columns += [(joint, tokens[i + 2 + k] if i + 2 + k < len(tokens) else "?") for k in range(n)]
    return columns


def check_motion(path, text, frames):
    """Every frame line complete, numeric and finite: a truncated file, or NaN/inf/1e300 in a
    channel, is refused with the joint and the frame (not left to the importer or to synthesis)."""
    hierarchy, motion = text.split("MOTION", 1)
    try:
        columns = _channels(hierarchy)
    except DualPoseError as exc:
        raise DualPoseError(f"{path.name}: {exc}: export it again") from None
    lines = [ln for ln in motion.split("\n")[1:] if ln.strip()]
    lines = [ln for ln in lines if not ln.lstrip().startswith(("Frames", "Frame Time"))]
    if len(lines) < frames:
        raise DualPoseError(f"{path.name} is truncated: the header says {frames} frames, the file holds "
                            f"{len(lines)}; export or download it again")
    width = len(columns)
    for f, line in enumerate(lines[frames:], start=frames):   # Blender's importer reads them all
        parts = line.split()
        if len(parts) != width or not all(_is_number(v) for v in parts):
            raise DualPoseError(f"{path.name}: text after its {frames} frames (frame line {f + 1}: "
                                f"{line.strip()[:40]!r}): delete it, or export the file again")
    for f, line in enumerate(lines[:frames]):
        parts = line.split()
        if len(parts) != width:
            raise DualPoseError(f"{path.name}: frame {f} has {len(parts)} values, the hierarchy needs {width} "
                                "(a truncated or damaged file); export it again")
        try:
            values = [float(v) for v in parts]
        except ValueError:
            bad = next(k for k, v in enumerate(parts) if not _is_number(v))
            raise DualPoseError(f"{path.name}: frame {f}, joint {columns[bad][0]} {columns[bad][1]}: "
                                f"{parts[bad]!r} is not a number; fix or re-export the file") from None
        for k, v in enumerate(values):
            if not (math.isfinite(v) and abs(v) <= BVH_LIMIT):
                raise DualPoseError(f"{path.name}: frame {f}, joint {columns[k][0]} {columns[k][1]} is {v} "
                                    f"(non-finite or beyond {BVH_LIMIT:g}); fix that frame or re-export the file")


def _is_number(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


def import_bvh(path, scene=None, unit=None):
    """Import a BVH scaled to metres; returns (armature, source fps). The unit (its name and
    metres per unit) is found from the skeleton unless given, and kept on the armature as
    ``obj["dualpose_unit"]`` for the clip's source."""
    path, fps = check_bvh(path)
    unit = unit or bvh_unit(path)
    before = set(bpy.data.objects)
    try:
        bpy.ops.import_anim.bvh(filepath=str(path), global_scale=unit[1], rotate_mode="NATIVE",
                                update_scene_fps=False, update_scene_duration=False)
    except RuntimeError as exc:
        raise DualPoseError(f"{path.name}: Blender's BVH importer failed: {str(exc).strip().splitlines()[-1]}") \
            from None
    new = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
    if not new:
        raise DualPoseError(f"{path.name}: the BVH import made no armature")
    new[0]["dualpose_unit"] = unit[0]
    return new[0], fps


def import_amc(path, asf=None, fps=asfamc.FPS):
    """Import an AMC motion with its ASF skeleton (``asf``, or the one beside it) through the BVH
    path: the armature, bone names and every later step are the BVH import's. Returns
    (armature, fps)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise DualPoseError(f"file not found: {path}" + (" (a folder: give the .amc files in it)"
                                                         if path.is_dir() else ""))
    asf = pathlib.Path(asf) if asf else asfamc.skeleton_for(path)
    if not asf.is_file():
        raise DualPoseError(f"skeleton not found: {asf}")
    skeleton = asfamc.Skeleton(asf)
    motion, frames = asfamc.read_motion(path, skeleton)
    unit = ("cmu" if abs(skeleton.metres - units.CMU) < 1e-9 else f"asf {skeleton.metres:.6g} m", skeleton.metres)
    with tempfile.TemporaryDirectory(prefix="dualpose-amc-") as tmp:
        bvh = pathlib.Path(tmp) / f"{path.stem}.bvh"   # the armature and action take the clip's name
        bvh.write_text(asfamc.to_bvh(skeleton, motion, frames, fps))
        obj, _ = import_bvh(bvh, unit=unit)
    return obj, float(fps)


def import_mocap(path, asf=None):
    """A BVH, or an AMC with its ASF skeleton: (armature, fps)."""
    return import_amc(path, asf) if asfamc.is_amc(path) else import_bvh(path)

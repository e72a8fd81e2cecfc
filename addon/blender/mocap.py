"""Importing mocap files (BVH, FBX, and ASF/AMC through BVH) into the scene, in metres."""
import math
import pathlib
import sys
import tempfile

import bpy

from ...model.base.errors import DualPoseError
from ...model.synthesis import synthesis
from ..formats import asfamc, units


def note(text, level="note"):
    """One line on stderr, named as the CLI's error lines are (``dualpose synth: note: ...``). The
    leading \r puts it over a progress line (core/progress.py) instead of after it."""
    command = _command()
    sys.stderr.write(f"\rdualpose{' ' + command if command else ''}: {level}: {text}\n")
    sys.stderr.flush()


def _command():
    """The CLI command running this import (the import path is shared by the UI and every command)."""
    frame = sys._getframe(1)
    while frame is not None:
        args = frame.f_locals.get("args")
        if (frame.f_code.co_name == "run" and frame.f_globals.get("__name__", "").endswith(".cli")
                and isinstance(getattr(args, "command", None), str)):
            return args.command
        frame = frame.f_back
    return None


def bvh_unit(path):
    """(unit name, metres per unit) of a BVH file, from its rest skeleton's size
    (formats/units.py): cgspeed's CMU units, cm, m (Blender's own exporter), mm or inches."""
    return _bvh_unit(path)[:2]


def _bvh_unit(path):
    """(unit name, metres per unit, span in file units)."""
    path = pathlib.Path(path)
    with open(path, errors="replace") as f:
        hierarchy = f.read().split("MOTION", 1)[0]
    parents, offsets = bvh_skeleton(hierarchy)
    span = units.span(parents, offsets)
    return (*units.choose(span, path.name, cgspeed="LHipJoint" in hierarchy or "lhipjoint" in hierarchy), span)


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
    """(path, fps) of a mocap file checked before any work: a BVH's header and every frame, an
    AMC with its skeleton, an FBX's header. Refused with one line naming the file and the fix."""
    return _check(path)[:2]


def _check(path):
    """(path, fps, root moves) of a BVH; (path, fps, None) of the other formats."""
    path = pathlib.Path(path)
    if is_fbx(path):
        return check_fbx(path), None, None
    if asfamc.is_amc(path) and path.is_file():
        return path, read_amc(path)[3], None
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
    synthesis.check_length(frames, 1.0 / frame_time, path.name)   # counted at 60 Hz, as synthesis will
    moves = check_motion(path, text, frames)
    return path, 1.0 / frame_time, moves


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
    channel, is refused with the joint and the frame (not left to the importer or to synthesis).
    Returns whether the root moves: False for a root without position channels (motion in place),
    or with positions that never change."""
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
    root = columns[0][0] if columns else None
    position = [k for k, (joint, channel) in enumerate(columns) if joint == root and "position" in channel.lower()]
    first = None
    moves = False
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
        if position and not moves:
            here = [values[k] for k in position]
            first = here if first is None else first
            moves = here != first
    return moves


def _is_number(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


ROOT_MOTION = "dualpose_root_motion"   # False on an armature whose file has no root motion


def import_bvh(path, scene=None, unit=None, name=None, span=None):
    """Import a BVH scaled to metres; returns (armature, source fps). The unit (its name and
    metres per unit) is found from the skeleton unless given, and kept on the armature as
    ``obj["dualpose_unit"]`` for the clip's source. One line on stderr says the unit and the height
    it gives (with ``span``, the skeleton's in file units, where the unit is given), and a root that
    never moves, kept as ``obj[ROOT_MOTION] = False``. ``name``: the file the line names (an AMC's,
    for the BVH written from it)."""
    path, fps, moves = _check(path)
    name = name or path.name
    if unit is None:
        unit_name, metres, span = _bvh_unit(path)
        unit = (unit_name, metres)
    level, text = units.report(name, unit[0], span, unit[1]) if span is not None else ("note", name)
    if not moves:
        text += ("; its root has no position channels, or they never change: the motion is in place, so the clip "
                 "has no root motion (eval skips its root translation figures)")
    if span is not None or not moves:
        note(text, level)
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
    if not moves:
        new[0][ROOT_MOTION] = False
    return new[0], fps


def read_amc(path, asf=None, fps=asfamc.FPS):
    """(skeleton, motion, frames, fps) of an AMC with its ASF (``asf``, or the one beside it), checked
    before any work: a clip long enough at 60 Hz, and a skeleton the motion can belong to (the
    bones of another actor's ASF are a warning line; bones the ASF lacks are refused)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise DualPoseError(f"file not found: {path}" + (" (a folder: give the .amc files in it)"
                                                         if path.is_dir() else ""))
    given = asf is not None
    asf = pathlib.Path(asf) if given else asfamc.skeleton_for(path)
    if not asf.is_file():
        raise DualPoseError(f"skeleton not found: {asf}")
    skeleton = asfamc.Skeleton(asf)
    motion, frames = asfamc.read_motion(path, skeleton)
    synthesis.check_length(frames, fps, path.name)
    return skeleton, motion, frames, float(fps), given


def import_amc(path, asf=None, fps=asfamc.FPS):
    """Import an AMC motion with its ASF skeleton (``asf``, or the one beside it) through the BVH
    path: the armature, bone names and every later step are the BVH import's. Returns
    (armature, fps)."""
    path = pathlib.Path(path)
    skeleton, motion, frames, fps, given = read_amc(path, asf, fps)
    why = asfamc.mismatch(path, skeleton, motion, named=given)
    if why:
        note(why, "warning")
    unit = ("cmu" if abs(skeleton.metres - units.CMU) < 1e-9 else f"asf {skeleton.metres:.6g} m", skeleton.metres)
    with tempfile.TemporaryDirectory(prefix="dualpose-amc-") as tmp:
        bvh = pathlib.Path(tmp) / f"{path.stem}.bvh"   # the armature and action take the clip's name
        bvh.write_text(asfamc.to_bvh(skeleton, motion, frames, fps))
        obj, _ = import_bvh(bvh, unit=unit, name=path.name, span=skeleton.span())
    return obj, fps


def is_fbx(path):
    return pathlib.Path(path).suffix.lower() == ".fbx"


FBX_MAGIC = b"Kaydara FBX Binary"


def check_fbx(path):
    """An FBX file Blender's importer can read (binary; it reads no ASCII FBX), before any work."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise DualPoseError(f"{path} is a folder, not an FBX file: give the files in it ({path}/*.fbx)")
    if not path.is_file():
        raise DualPoseError(f"file not found: {path}")
    with open(path, "rb") as f:
        head = f.read(1024)
    if not head.startswith(FBX_MAGIC):
        ascii_fbx = b"FBXHeaderExtension" in head or head.lstrip().startswith(b"; FBX")
        raise DualPoseError(f"{path.name} is " + ("an ASCII FBX, which Blender's FBX importer cannot read: export it "
                                                   "again as binary FBX" if ascii_fbx else
                                                   "not an FBX file (no binary FBX header): export it again as FBX"))
    return path


def import_fbx(path):
    """Import an FBX through Blender's own importer, in metres; returns (armature, fps). Its one
    animated armature is taken; a wrong unit setting (a skeleton Blender reads 100 times too large
    or small) is found from the skeleton's size, said in a note line and undone by importing again
    at the right scale."""
    path = check_fbx(path)
    before = {kind: set(getattr(bpy.data, kind)) for kind in _IMPORTED}
    obj = _import_fbx(path, 1.0)
    span = _span_m(obj)
    label, factor = units.fbx_factor(span, path.name)
    if factor != 1.0:   # what the first import made goes (its action would name the second '.001')
        for kind, old in before.items():
            ids = getattr(bpy.data, kind)
            for block in [b for b in ids if b not in old]:
                ids.remove(block)
        obj = _import_fbx(path, factor)
    level, text = units.report(path.name, label, span, factor)
    note(text, level)
    scene = obj.users_scene[0]
    fps = scene.render.fps / scene.render.fps_base   # the importer sets the scene's rate from the file
    frames = obj.animation_data.action.frame_range
    synthesis.check_length(int(round(frames[1] - frames[0])) + 1, fps, path.name)
    obj["dualpose_unit"] = "m" if factor == 1.0 else f"fbx {label}"
    return obj, fps


_IMPORTED = ("objects", "armatures", "meshes", "materials", "actions", "images", "textures", "cameras", "lights")


def _import_fbx(path, scale):
    before = set(bpy.data.objects)
    try:
        bpy.ops.import_scene.fbx(filepath=str(path), global_scale=scale, use_anim=True)
    except RuntimeError as exc:
        raise DualPoseError(f"{path.name}: Blender's FBX importer failed: {str(exc).strip().splitlines()[-1]}") \
            from None
    new = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
    animated = [o for o in new if o.animation_data and o.animation_data.action]
    if not new:
        raise DualPoseError(f"{path.name}: the FBX holds no armature (skeleton): export the rig with it")
    if not animated:
        raise DualPoseError(f"{path.name}: the FBX's armature '{new[0].name}' has no animation: export it with "
                            "its animation baked (Bake Animation in Blender's FBX export)")
    if len(animated) > 1:
        raise DualPoseError(f"{path.name} holds {len(animated)} animated armatures "
                            f"({', '.join(o.name for o in animated)}): export one per file")
    _object_keys(animated[0], path)
    return animated[0]


def _span_m(obj):
    """The rest skeleton's span (units.span) in metres: bone heads, and the tips of leaf bones."""
    bones = list(obj.data.bones)
    index = {b.name: i for i, b in enumerate(bones)}
    world = obj.matrix_world
    heads = [world @ b.head_local for b in bones]
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    offsets = [tuple(heads[i] - heads[p]) if p >= 0 else (0.0, 0.0, 0.0) for i, p in enumerate(parents)]
    for i, b in enumerate(bones):
        if not b.children:
            parents.append(i)
            offsets.append(tuple(world @ b.tail_local - heads[i]))
    return units.span(parents, offsets)


def _object_keys(obj, path):
    """The importer keys the armature object's own transform on every frame: the fast sampler reads
    only bone curves, so a transform that moves is refused and a constant one is made the object's
    (what Blender shows at every frame), for both samplers to see the same motion."""
    from . import animdata
    curves = [c for c in animdata.fcurves(obj) if not c.data_path.startswith("pose.")]
    moving = sorted({c.data_path for c in curves
                     if max(k.co[1] for k in c.keyframe_points) - min(k.co[1] for k in c.keyframe_points) > 1e-6})
    if moving:
        raise DualPoseError(f"{path.name}: the armature object itself is animated ({', '.join(moving)}), and "
                            "DualPose reads the motion of its bones: move that motion onto the root bone, "
                            "or export with the armature's transform unanimated")
    for c in curves:
        values = getattr(obj, c.data_path, None)
        if values is not None and c.keyframe_points:
            values[c.array_index] = c.keyframe_points[0].co[1]
    bpy.context.view_layer.update()   # matrix_world from them


def import_mocap(path, asf=None):
    """A BVH, an FBX, or an AMC with its ASF skeleton: (armature, fps)."""
    if is_fbx(path):
        return import_fbx(path)
    return import_amc(path, asf) if asfamc.is_amc(path) else import_bvh(path)

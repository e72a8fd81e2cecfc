"""Acclaim ASF/AMC (CMU's own format, and HDM05's) read and written out as BVH text (no bpy).

Blender has no ASF/AMC importer, so a clip goes through the one BVH path: every bone becomes a
BVH joint at its start, with its rest direction·length as its child's OFFSET (rest frames are the
world's, as in the ASF), and the local rotation ``C·M·C⁻¹`` as Z-Y-X Euler channels, where ``C``
is the bone's ``axis`` (applied in its stated order) and ``M`` the frame's ``dof`` rotations
(applied in the order the ASF lists them). The root adds its ``order``'d translation.
"""
import math
import pathlib
import re

import torch

from ...model.base import rotations
from ...model.base.errors import DualPoseError
from . import units

FPS = 120   # CMU's and HDM05's capture rate; AMC files do not state one


class Bone:
    def __init__(self, name):
        self.name, self.direction, self.length = name, (0.0, 0.0, 0.0), 0.0
        self.axis, self.axis_order, self.dof, self.parent = (0.0, 0.0, 0.0), "XYZ", [], None


class Skeleton:
    """An ASF file: ``bones`` by name (the root first), ``metres`` per length unit, angles in
    degrees (``angle rad`` files are converted on reading)."""

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self.metres, self.degrees = units.CMU, True
        root = Bone("root")
        root.dof = ["tx", "ty", "tz", "rx", "ry", "rz"]
        self.position = (0.0, 0.0, 0.0)
        self.bones = {"root": root}
        section, bone = None, None
        for number, line in enumerate(_lines(self.path), 1):
            words = line.split()
            if not words:
                continue
            if words[0].startswith(":"):
                section = words[0][1:].lower()
                continue
            try:
                bone = self._read(section, words, bone)
            except (ValueError, IndexError, KeyError) as exc:
                raise DualPoseError(f"{self.path.name}, line {number}: cannot read {line.strip()!r} "
                                    f"({exc}); is it an Acclaim ASF skeleton?") from None
        if len(self.bones) < 2 or not any(b.parent for b in self.bones.values()):
            raise DualPoseError(f"{self.path.name}: no :bonedata and :hierarchy, so no skeleton; "
                                "pass the .asf that belongs to the motion")
        if not self.degrees:
            for b in self.bones.values():
                b.axis = tuple(math.degrees(a) for a in b.axis)

    def _read(self, section, words, bone):
        key = words[0].lower()
        if section == "units":
            if key == "length":
                self.metres = 0.0254 / float(words[1])   # `length L`: 1 unit = 1/L inch
            elif key == "angle":
                self.degrees = words[1].lower().startswith("deg")
        elif section == "root":
            root = self.bones["root"]
            if key == "order":
                root.dof = [w.lower() for w in words[1:]]
            elif key == "axis":
                root.axis_order = words[1].upper()
            elif key == "position":
                self.position = tuple(float(v) for v in words[1:4])
            elif key == "orientation":
                root.axis = tuple(float(v) for v in words[1:4])
        elif section == "bonedata":
            if key == "begin":
                return Bone("")
            if key == "end":
                self.bones[bone.name] = bone
                return None
            if key == "name":
                bone.name = words[1]
            elif key == "direction":
                bone.direction = tuple(float(v) for v in words[1:4])
            elif key == "length":
                bone.length = float(words[1])
            elif key == "axis":
                bone.axis, bone.axis_order = tuple(float(v) for v in words[1:4]), words[4].upper()
            elif key == "dof":
                bone.dof = [w.lower() for w in words[1:]]
                moving = [d for d in bone.dof if d not in ("rx", "ry", "rz")]
                if moving:
                    raise ValueError(f"bone {bone.name} has dof {' '.join(moving)}: only rotations "
                                     "are supported away from the root")
        elif section == "hierarchy" and key not in ("begin", "end"):
            for child in words[1:]:
                self.bones[child].parent = words[0]
        return bone

    def children(self, name):
        return [b.name for b in self.bones.values() if b.parent == name]


def _lines(path):
    """Lines without comments. The real files hold Latin-1 bytes in their comments."""
    try:
        text = pathlib.Path(path).read_bytes().decode("latin-1")
    except OSError as exc:
        raise DualPoseError(f"cannot read {path}: {exc.strerror}") from None
    return [ln.split("#", 1)[0] for ln in text.splitlines()]


def read_motion(path, skeleton):
    """{bone: [frames, len(dof)] float64 tensor} of an AMC file, frames in file order."""
    path = pathlib.Path(path)
    frames, current = [], None
    for number, line in enumerate(_lines(path), 1):
        words = line.split()
        if not words or words[0].startswith(":"):
            continue
        if len(words) == 1 and words[0].isdigit():
            current = {}
            frames.append(current)
            continue
        bone = skeleton.bones.get(words[0])
        if current is None or bone is None:
            raise DualPoseError(f"{path.name}, line {number}: {words[0]!r} is "
                                + ("not a bone of " + skeleton.path.name if current is not None
                                   else "outside any frame") + "; pass the .asf this motion was captured with")
        try:
            values = [float(v) for v in words[1:]]
        except ValueError:
            raise DualPoseError(f"{path.name}, line {number}: {line.strip()!r} holds a value that is "
                                "not a number; fix or export the file again") from None
        if len(values) != len(bone.dof) or not all(math.isfinite(v) for v in values):
            raise DualPoseError(f"{path.name}, line {number}: bone {bone.name} needs {len(bone.dof)} finite "
                                f"values ({' '.join(bone.dof)}), the line has {words[1:]}")
        current[bone.name] = values
    if len(frames) < 3:
        raise DualPoseError(f"{path.name}: {len(frames)} frames; IMU synthesis needs at least 3 "
                            "(is it an AMC motion file?)")
    motion = {}
    for name, bone in skeleton.bones.items():
        if bone.dof:
            rows = [f.get(name, [0.0] * len(bone.dof)) for f in frames]
            motion[name] = torch.tensor(rows, dtype=torch.float64)
    return motion, len(frames)


def local_rotations(skeleton, motion, frames):
    """{bone: [frames, 3, 3]} the rotation ``C·M·C⁻¹`` of each bone against its parent."""
    out = {}
    for name, bone in skeleton.bones.items():
        c = rotations.euler_to_matrix(torch.tensor(bone.axis, dtype=torch.float64).deg2rad(), bone.axis_order)
        angles = torch.zeros(frames, 3, dtype=torch.float64)
        order = ""
        for k, d in enumerate(bone.dof):
            if d in ("rx", "ry", "rz"):
                angles[:, "xyz".index(d[1])] = motion[name][:, k]
                order += d[1].upper()
        m = (rotations.euler_to_matrix(angles.deg2rad(), order) if order
             else torch.eye(3, dtype=torch.float64).expand(frames, 3, 3))
        out[name] = c @ m @ c.T
    return out


def root_translation(skeleton, motion):
    """[frames, 3] root position (length units): the ASF ``position`` plus the AMC's tx/ty/tz."""
    root = skeleton.bones["root"]
    frames = motion["root"].shape[0]
    pos = torch.tensor(skeleton.position, dtype=torch.float64).expand(frames, 3).clone()
    for k, d in enumerate(root.dof):
        if d in ("tx", "ty", "tz"):
            pos[:, "xyz".index(d[1])] += motion["root"][:, k]
    return pos


def to_bvh(skeleton, motion, frames, fps=FPS):
    """The clip as BVH text (Y up, as the ASF), in the ASF's length units."""
    local = local_rotations(skeleton, motion, frames)
    order = []   # joints in the BVH's depth-first order
    out = ["HIERARCHY"]

    def joint(name, depth, offset):
        pad = "  " * depth
        out.append(f"{pad}{'ROOT' if name == 'root' else 'JOINT'} {name}")
        out.append(pad + "{")
        out.append(f"{pad}  OFFSET {offset[0]:.6f} {offset[1]:.6f} {offset[2]:.6f}")
        channels = "Xposition Yposition Zposition " if name == "root" else ""
        out.append(f"{pad}  CHANNELS {6 if name == 'root' else 3} {channels}Zrotation Yrotation Xrotation")
        order.append(name)
        bone = skeleton.bones[name]
        tip = [d * bone.length for d in bone.direction]
        kids = skeleton.children(name)
        for child in kids:
            joint(child, depth + 1, tip)
        if not kids:
            out.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}",
                        pad + "  }"])
        out.append(pad + "}")

    joint("root", 0, (0.0, 0.0, 0.0))
    columns = [root_translation(skeleton, motion)]
    for name in order:
        xyz = rotations.matrix_to_euler_zyx(local[name]).rad2deg()
        columns.append(xyz.flip(-1))   # Z, Y, X as the channels list them
    table = torch.cat(columns, 1)
    out += ["MOTION", f"Frames: {frames}", f"Frame Time: {1.0 / fps!r}"]
    out += [" ".join(f"{v:.6f}" for v in row) for row in table.tolist()]
    return "\n".join(out) + "\n"


def is_amc(path):
    return pathlib.Path(path).suffix.lower() == ".amc"


def skeleton_for(amc):
    """The .asf beside an .amc: the one whose name starts the clip's (HDM_bd.asf for
    HDM_bd_kick_001_120.amc, 11.asf for 11_01.amc), or the folder's only one."""
    amc = pathlib.Path(amc)
    candidates = sorted(p for p in amc.parent.iterdir() if p.suffix.lower() == ".asf")
    named = [p for p in candidates if re.match(re.escape(p.stem) + r"(_|$)", amc.stem, re.IGNORECASE)]
    found = named or (candidates if len(candidates) == 1 else [])
    if not found:
        raise DualPoseError(f"{amc.name}: no .asf skeleton found beside it "
                            f"({len(candidates)} .asf files in {amc.parent}); pass --asf SKELETON.asf")
    return max(found, key=lambda p: len(p.stem))

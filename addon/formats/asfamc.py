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
            if section == "hierarchy" and words[0].lower() not in ("begin", "end"):
                self._undefined(words, number)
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

    def _undefined(self, words, number):
        """A :hierarchy line naming a bone :bonedata never defined (its begin ... end block lost)."""
        missing = next((w for w in words if w not in self.bones), None)
        if missing is not None:
            raise DualPoseError(f"{self.path.name}, line {number}: bone '{missing}' is used in :hierarchy but never "
                                "defined in :bonedata (its begin ... end block is missing); restore it, or use "
                                "the original .asf")

    def span(self):
        """The skeleton's span (formats/units.py) in length units: bones from their starts, and the
        leaves' tips."""
        names = list(self.bones)
        index = {n: i for i, n in enumerate(names)}
        parents, offsets = [], []
        for n in names:
            parent = self.bones[n].parent
            parents.append(index[parent] if parent in index else -1)
            offsets.append(self._tip(parent) if parent in index else (0.0, 0.0, 0.0))
        for n in names:
            if not self.children(n):
                parents.append(index[n])
                offsets.append(self._tip(n))
        return units.span(parents, offsets)

    def _tip(self, name):
        bone = self.bones[name]
        return tuple(d * bone.length for d in bone.direction)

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
    lines = _lines(path)
    last = max((n for n, ln in enumerate(lines, 1) if ln.split()), default=0)   # a cut file ends mid-frame
    for number, line in enumerate(lines, 1):
        words = line.split()
        if not words or words[0].startswith(":"):
            continue
        if len(words) == 1 and words[0].isdigit():
            current = {}
            frames.append(current)
            continue
        bone = skeleton.bones.get(words[0])
        cut = (any(b.startswith(words[0]) for b in skeleton.bones) if bone is None else _short(words, bone))
        if number == last and current is not None and cut:
            raise _truncated(path, number, len(frames), f"its last line {line.strip()!r} is cut short")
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
    if len(frames) > 1 and len(frames[-1]) < len(frames[0]):
        lost = [b for b in frames[0] if b not in frames[-1]]
        raise _truncated(path, last, len(frames), f"its last frame lacks {len(lost)} bones ({', '.join(lost[:3])}"
                                                  f"{', ...' if len(lost) > 3 else ''}) the others have")
    if len(frames) < 3:
        raise DualPoseError(f"{path.name}: {len(frames)} frames; IMU synthesis needs at least 3 "
                            "(is it an AMC motion file?)")
    motion = {}
    for name, bone in skeleton.bones.items():
        if bone.dof:
            rows = [f.get(name, [0.0] * len(bone.dof)) for f in frames]
            motion[name] = torch.tensor(rows, dtype=torch.float64)
    return motion, len(frames)


def _short(words, bone):
    """A line with fewer values than its bone's dofs, or a number cut to nothing."""
    try:
        [float(v) for v in words[1:]]
    except ValueError:
        return True
    return len(words) - 1 < len(bone.dof)


def _truncated(path, number, frames, why):
    return DualPoseError(f"{path.name} is truncated at line {number}, in frame {frames} ({why}): the file is cut "
                         "short; download or export it again (or delete the broken last frame)")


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


def _names(stem, clip):
    """Whether a skeleton named ``stem`` is named for the clip ``clip`` (HDM_bd for HDM_bd_kick_001)."""
    return re.match(re.escape(stem) + r"(_|$)", clip, re.IGNORECASE) is not None


SINK = 0.05    # m: the feet through the floor (y = 0) in half the frames; the clips' own skeletons: under 0.03
FLOAT = 0.06   # m: the feet above it even in their lowest 5 % of frames; the clips' own skeletons: under 0.045


def mismatch(amc, skeleton, motion, named=True):
    """Why ``skeleton`` may be another actor's than the motion's, as one warning line (None when
    nothing says so). For an ASF not named for the clip: with ``named`` (an ASF the user gave), the
    file names, where they follow an actor scheme (HDM05's HDM_<actor>_..., CMU's <subject>_<trial>)
    or the clip's own ASF lies beside it; and the feet: another actor's root heights put a
    skeleton's feet through the floor or above it (a third of HDM05's wrong pairs, none of its own)."""
    amc, asf = pathlib.Path(amc), skeleton.path
    if _names(asf.stem, amc.stem):
        return None
    low = lowest_foot(skeleton, motion) * skeleton.metres
    sink, lift = -float(low.median()), float(low.quantile(0.05))
    feet = (f"its feet go {sink * 100:.0f} cm through the floor in half the frames" if sink > SINK else
            f"its feet stay {lift * 100:.0f} cm above the floor" if lift > FLOAT else None)
    head, clip = asf.stem.lower().split("_"), amc.stem.lower().split("_")
    scheme = len(clip) > len(head) and clip[:len(head) - 1] == head[:-1] and (
        len(head) > 1 or (head[0].isdigit() and clip[0].isdigit()))
    own = [p for p in sorted(amc.parent.iterdir()) if p.suffix.lower() == ".asf" and _names(p.stem, amc.stem)]
    actor = "_".join(amc.stem.split("_")[:len(head)])
    fix = (f"pass --asf {own[0].name if own else actor + '.asf'} (or leave --asf out to use the one beside the clip)"
           if own or scheme else "pass the .asf this motion was captured with")
    if named and (scheme or own):
        return (f"{amc.name} is actor {actor}'s motion, but {asf.name} is another actor's skeleton"
                + (f" ({feet})" if feet else "") + f": the bone lengths are not the motion's; {fix}")
    if feet:
        return f"{amc.name} with {asf.name}: {feet}, so the skeleton's legs do not fit the motion; {fix}"
    return None


def lowest_foot(skeleton, motion):
    """[frames] the lowest foot or toe end (length units, Y up) of each frame; every leaf's tip on
    a skeleton that names no foot."""
    ends = bone_ends(skeleton, motion)
    feet = [n for n in ends if "foot" in n.lower() or "toe" in n.lower()]
    feet = feet or [n for n in ends if n != "root" and not skeleton.children(n)]
    return torch.stack([ends[n][:, 1] for n in feet]).amin(0)


def bone_ends(skeleton, motion):
    """{bone: [frames, 3]} where each bone ends (length units, Y up), by the ASF formulas."""
    frames = motion["root"].shape[0]
    local = local_rotations(skeleton, motion, frames)
    glob, end = {}, {}
    order, i = ["root"], 0
    while i < len(order):   # parents before children
        order += skeleton.children(order[i])
        i += 1
    for name in order:
        bone = skeleton.bones[name]
        parent = bone.parent
        glob[name] = local[name] if parent is None else glob[parent] @ local[name]
        start = root_translation(skeleton, motion) if parent is None else end[parent]
        end[name] = start + glob[name] @ torch.tensor(skeleton._tip(name), dtype=torch.float64)
    return end

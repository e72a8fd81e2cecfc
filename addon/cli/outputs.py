"""The output rule, one for every command (docs/index.md "What an output may replace"), checked
before any work, so a bad output costs nothing and loses nothing:

- an output's name fits the file system, its folder exists (or, for an output folder, can be
  made) and is writable;
- a file already there is replaced only by one of its own kind: a report by a report, a chart by
  a chart, a .blend by a .blend (the previous kept as .blend1), a checkpoint only with --force or
  --resume; a file of another kind is never replaced;
- no output names an input (common.check_outputs).

No torch or bpy here: the rule answers in the time argparse does."""
import json
import os
import pathlib
import zipfile

from ...model.base.errors import DualPoseError
from ...model.base.files import NAME_MAX
from .common import UsageError

FOLDER, REPORT, CHART, CHECKPOINT, BLEND = "folder", "report", "chart", "checkpoint", "blend"
KIND_NAMES = {REPORT: "a JSON report", CHART: "an SVG chart", CHECKPOINT: "a DualPose checkpoint",
              BLEND: "a .blend file"}

# Each command's outputs (argparse dests) and their kinds; live's --record/--take keep their own
# stricter rule (never replaced without --force, live.py).
OUTPUTS = {
    "synth": {"out": FOLDER, "plot": CHART},
    "train": {"out": CHECKPOINT},
    "eval": {"json": REPORT, "root_plot": CHART},
    "table": {"out": FOLDER, "png": CHART},
    "bake": {"out": BLEND},
    "demo": {"out": FOLDER},
    "build": {"out": FOLDER, "repo": FOLDER},
}

_BLEND_MAGIC = (b"BLENDER", b"\x28\xb5\x2f\xfd", b"\x1f\x8b")   # plain, zstd- and gzip-compressed


def kind_of(path):
    """What an existing file is, as far as the rule needs: one of the kinds, or None."""
    p = pathlib.Path(path)
    with open(p, "rb") as f:
        head = f.read(1024)
    if head.startswith(_BLEND_MAGIC):
        return BLEND
    if head.startswith(b"PK\x03\x04"):   # torch.save's zip: a checkpoint pickles its state_dict
        try:
            with zipfile.ZipFile(p) as z:
                pickle = next((n for n in z.namelist() if n.endswith("/data.pkl")), None)
                return CHECKPOINT if pickle and b"state_dict" in z.read(pickle) else None
        except (zipfile.BadZipFile, OSError):
            return None
    text = head.lstrip()
    if text.startswith(b"<svg") or (text.startswith(b"<?xml") and b"<svg" in head):
        return CHART
    if text.startswith((b"{", b"[")) and p.stat().st_size < 64 << 20:
        try:
            json.loads(p.read_text())
            return REPORT
        except (ValueError, UnicodeDecodeError):
            return None
    return None


def _given(args):
    """(flag, path, kind) of each output the command was given."""
    for dest, kind in OUTPUTS.get(args.command, {}).items():
        value = getattr(args, dest, None)
        if isinstance(value, (str, pathlib.Path)) and str(value) not in ("", "-"):
            yield "--" + dest.replace("_", "-"), pathlib.Path(value), kind


def check_names(args):
    """Each part of every output's name within the file system's limit (a 300-character name
    raised OSError deep inside a save). First, as every later check asks the file system."""
    for flag, path, _ in _given(args):
        for part in path.parts:
            size = len(part.encode())
            if size > NAME_MAX:
                raise UsageError(f"{flag}: the name '{part[:40]}...' is {size} bytes, more than a file name may "
                                 f"be ({NAME_MAX}): give a shorter name", f"dualpose {args.command}")


def check_place(flag, path, folder=False):
    """The folder an output goes in: there (or makeable, for an output folder) and writable."""
    p = pathlib.Path(path)
    if folder:
        if p.exists() and not p.is_dir():
            raise DualPoseError(f"{flag} {p} is a file, not a folder: give a folder for the output")
        parent = next(a for a in [p, *p.parents] if a.exists() or str(a) in ("", "."))
    else:
        if p.is_dir():
            raise DualPoseError(f"{flag} {p} is a folder: give a file name for the output")
        parent = p.parent if str(p.parent) else pathlib.Path(".")
        if not parent.is_dir():
            raise DualPoseError(f"{flag}: the folder {parent} does not exist: create it, or write the output "
                                "elsewhere")
    if not parent.is_dir():
        raise DualPoseError(f"{flag}: {parent} is a file, not a folder: write the output elsewhere")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise DualPoseError(f"{flag}: cannot write in {parent} (permission denied): write the output elsewhere")


def check_replace(flag, path, kind, force=False, command="dualpose"):
    """A file already at an output's name: replaced only by its own kind (a checkpoint only
    when asked)."""
    p = pathlib.Path(path)
    if kind == BLEND and p.suffix.lower() != ".blend":
        raise UsageError(f"{flag} {p}: this writes a .blend file; name it {p.with_suffix('.blend').name}", command)
    if not p.is_file():
        return
    there = kind_of(p)
    if there != kind:
        what = KIND_NAMES.get(there, "not " + KIND_NAMES[kind])
        raise UsageError(f"{flag} {p} exists and is {what}: it would be replaced by {KIND_NAMES[kind]}; "
                         "give a new name", command)
    if kind == CHECKPOINT and not force:
        raise UsageError(f"{flag} {p}: a checkpoint is already there; give a new name, --resume to continue "
                         "its run, or --force to replace it", command)


def check(args):
    """Every output of the parsed command, by the rule above (names: check_names, at parse)."""
    force = getattr(args, "force", False) or getattr(args, "resume", False)
    for flag, path, kind in _given(args):
        check_place(flag, path, folder=kind == FOLDER)
        if kind == CHART:   # a chart named x.png is written as x.svg
            path = path.with_suffix(".svg")
        if kind != FOLDER:
            check_replace(flag, path, kind, force, f"dualpose {args.command}")

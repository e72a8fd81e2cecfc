"""Small helpers shared by the subcommand modules."""
import math
import pathlib

from ...model.errors import DualPoseError


class UsageError(Exception):
    """A usage error (exit 2): raised by a command's `check`, before any work."""

    def __init__(self, message, prog="dualpose"):
        super().__init__(message)
        self.prog = prog

    def line(self):
        return f"{self.prog}: error: {self} (see {self.prog} --help)"


def add_json_flag(parser):
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def existing_file(path):
    p = pathlib.Path(path)
    if not p.is_file():
        raise DualPoseError(f"file not found: {p}")
    return p


def strict_json(value):
    """value with every non-finite float replaced by None (strict JSON parsers reject NaN/Infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def writable_output(path):
    """Check an output file's place before the work that fills it: its folder exists and is
    writable, and the path is not a folder. Returns the path."""
    import os
    p = pathlib.Path(path)
    if p.is_dir():
        raise DualPoseError(f"{p} is a folder: give a file name for the output")
    parent = p.parent if str(p.parent) else pathlib.Path(".")
    if not parent.is_dir():
        raise DualPoseError(f"the folder {parent} does not exist: create it, or write the output elsewhere")
    if not os.access(parent, os.W_OK):
        raise DualPoseError(f"cannot write in {parent} (permission denied): write the output elsewhere")
    return p


def saved_blend(path):
    """Save the open scene as ``path`` through a temporary file renamed when complete: a full disk
    or a failed save never leaves a half-written .blend or replaces the one there."""
    import bpy

    from ...model import files
    p = writable_output(path)
    with files.replacing(p) as tmp:
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, compress=False)
        if not tmp.exists():
            raise DualPoseError(f"Blender could not save {p}: check the free space on its disk")
    return p


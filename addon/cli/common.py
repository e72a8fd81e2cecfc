"""Small helpers shared by the subcommand modules."""
import math
import pathlib

from ...model.base.errors import DualPoseError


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
    if p.is_dir():
        raise DualPoseError(f"{p} is a folder, not a file: give the files in it (e.g. {p}/*{p.suffix or '.bvh'})")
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


def saved_blend(path, keep_previous=False):
    """Save the open scene as ``path`` through a temporary file renamed when complete: a full disk
    or a failed save never leaves a half-written .blend or replaces the one there. With
    keep_previous, a file already there is kept as ``path``1 (``x.blend1``), as Blender's own save
    does."""
    import bpy

    from ...model.base import files
    p = writable_output(path)
    with files.replacing(p) as tmp:
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, compress=False)
        if not tmp.exists():
            raise DualPoseError(f"Blender could not save {p}: check the free space on its disk")
        if keep_previous and p.is_file():
            _keep_previous(p)
    return p


def _keep_previous(p):
    """x.blend -> x.blend1 (a hard link, so x.blend stays in place until the new one replaces it)."""
    import os
    import shutil

    from ...model.base import files
    previous = p.with_name(p.name + "1")
    tmp = files.temp_beside(previous)
    try:
        os.link(p, tmp)
    except OSError:   # a file system without hard links: a copy
        shutil.copy2(p, tmp)
    os.replace(tmp, previous)



# Which options name inputs and which outputs, per command (the options' `dest`): an output that
# is an input is refused before any work (`eval --json D/clip.pt` replaced a clip with a report).
# bake --out may be its own --blend: the previous file is kept as .blend1 (bake.py).
IO = {
    "synth": (("bvh", "blend"), ("out", "plot")),
    "train": (("data", "root_from"), ("out",)),
    "eval": (("model", "data", "bvh"), ("json", "root_plot")),
    "table": (("data",), ("out", "png")),
    "live": (("model",), ("record", "take")),   # an existing --record/--take needs --force (live.py)
    "replay": (("take", "bvh"), ()),
    "bake": (("bvh", "model", "take"), ("out",)),
    "demo": (("bvh", "model"), ("out",)),
    "build": ((), ("out",)),
}
_SVG = ("plot", "png", "root_plot")   # a chart named x.png is written as x.svg


def _given(value):
    values = value if isinstance(value, (list, tuple)) else [value]
    return [pathlib.Path(v) for v in values if isinstance(v, (str, pathlib.Path)) and str(v) not in ("", "-")]


def _same(a, b):
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def _inside(path, folder):
    try:
        return folder.is_dir() and path.resolve().is_relative_to(folder.resolve())
    except OSError:
        return False


def check_outputs(args):
    """Raise UsageError when an output option names one of the command's inputs: the same file
    (through any link), a file inside an input folder, or an input folder itself."""
    inputs, outputs = IO.get(args.command, ((), ()))
    given_inputs = [(dest, p) for dest in inputs for p in _given(getattr(args, dest, None))]
    for dest in outputs:
        for out in _given(getattr(args, dest, None)):
            candidates = [out] + ([out.with_suffix(".svg")] if dest in _SVG else [])
            for inp_dest, inp in given_inputs:
                for o in candidates:
                    clash = _same(o, inp) or (o.is_file() and _inside(o, inp))
                    if clash:
                        raise UsageError(f"--{dest.replace('_', '-')} {out} would replace the input "
                                         f"--{inp_dest.replace('_', '-')} {inp}: write the output elsewhere",
                                         f"dualpose {args.command}")

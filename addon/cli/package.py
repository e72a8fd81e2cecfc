"""`dualpose validate` and `dualpose build`: Blender's own extension tool."""
import pathlib
import subprocess
import sys

from ...model.errors import DualPoseError
from ..core import paths
from .common import add_json_flag


def add_parser(sub):
    p = sub.add_parser("validate", help="validate blender_manifest.toml with Blender's extension tool")
    add_json_flag(p)
    p.set_defaults(run=run_validate)
    p = sub.add_parser("build", help="build the extension zip into dist/")
    p.add_argument("--out", default=None, help="output folder (default: dist/ in the checkout)")
    add_json_flag(p)
    p.set_defaults(run=run_build)


def blender_ext():
    import bpy
    tool = pathlib.Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core/bl_pkg/cli/blender_ext.py"
    if not tool.is_file():
        raise DualPoseError(f"Blender's extension tool is missing at {tool}; reinstall bpy / Blender")
    return tool


def _run_tool(*argv):
    proc = subprocess.run([sys.executable, str(blender_ext()), *argv], capture_output=True, text=True)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise DualPoseError(output.splitlines()[-1] if output else f"blender_ext {argv[0]} failed")
    return output


def run_validate(args):
    output = _run_tool("validate", str(paths.extension_root()))
    if not args.json:
        print(output)
    return {"valid": True, "manifest": str(paths.extension_root() / "blender_manifest.toml")}


def build_zip(out_dir=None):
    out = pathlib.Path(out_dir or paths.extension_root() / "dist").resolve()
    out.mkdir(parents=True, exist_ok=True)
    before = set(out.glob("*.zip"))
    _run_tool("build", "--source-dir", str(paths.extension_root()), "--output-dir", str(out))
    made = sorted(set(out.glob("*.zip")) - before) or sorted(out.glob("dualpose-*.zip"),
                                                               key=lambda p: p.stat().st_mtime)
    return made[-1]


def run_build(args):
    zip_path = build_zip(args.out)
    if not args.json:
        print(zip_path)
    return {"zip": str(zip_path), "bytes": zip_path.stat().st_size}

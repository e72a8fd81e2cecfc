"""`dualpose validate` and `dualpose build`: Blender's own extension tool."""
import os
import pathlib
import subprocess
import sys

from ...model.base.errors import DualPoseError
from ..core import paths
from .common import add_json_flag


def add_parser(sub):
    p = sub.add_parser("validate", help="validate blender_manifest.toml with Blender's extension tool")
    add_json_flag(p)
    p.set_defaults(run=run_validate)
    p = sub.add_parser("build", help="build the extension zip into dist/, and a repository to host (dist/repo/)")
    p.add_argument("--out", default=None, help="output folder (default: dist/ in the checkout)")
    p.add_argument("--repo", default=None, metavar="DIR",
                   help="the repository folder: the zip, index.json and index.html, for static hosting "
                        "(default: OUT/repo)")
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


def build_repository(zip_path, repo_dir):
    """A folder a studio can host (any static file server, or file://): the zip and the
    index.json (and index.html) that Blender's `extension server-generate` writes for it.
    Earlier DualPose zips in it are replaced: one version per repository."""
    import shutil
    repo = pathlib.Path(repo_dir).resolve()
    repo.mkdir(parents=True, exist_ok=True)
    for old in repo.glob("dualpose-*.zip"):
        if old.name != zip_path.name:
            old.unlink()
    target = repo / zip_path.name
    if target.resolve() != zip_path.resolve():
        target.unlink(missing_ok=True)
        try:
            os.link(zip_path, target)   # the same bytes, no second copy on disk
        except OSError:
            shutil.copy2(zip_path, target)
    _run_tool("server-generate", "--repo-dir", str(repo), "--html")
    index = repo / "index.json"
    if not index.is_file():
        raise DualPoseError(f"Blender's extension tool wrote no index.json in {repo}; reinstall bpy / Blender")
    return repo, index


def run_build(args):
    zip_path = build_zip(args.out)
    repo, index = build_repository(zip_path, args.repo or zip_path.parent / "repo")
    if not args.json:
        print(zip_path)
        print(f"repository: {repo} (host it, or add {repo.as_uri()} in Preferences > Get Extensions > "
              "Repositories)")
    return {"zip": str(zip_path), "bytes": zip_path.stat().st_size, "repository": str(repo), "index": str(index)}

"""`dualpose info`: versions of everything DualPose runs on.

It imports neither torch nor, in the venv, bpy (each takes seconds to load): versions come
from package metadata, the devices from torch's build and the GPU driver
(torch_env.probe_devices). Inside Blender, Blender's own version string and the add-on's
preferred device are used."""
import importlib.metadata
import sys

from ..core import paths, torch_env
from .common import add_json_flag


def add_parser(sub):
    p = sub.add_parser("info", help="print Blender, torch, pyserial and DualPose versions")
    add_json_flag(p)
    p.set_defaults(run=run, blender=False)   # the venv's entry loads no bpy for it


def extension_version():
    import tomllib
    with open(paths.extension_root() / "blender_manifest.toml", "rb") as f:
        return tomllib.load(f)["version"]


def pyserial_version():
    try:
        return importlib.metadata.version("pyserial")
    except importlib.metadata.PackageNotFoundError:
        try:   # Blender's Python may carry pyserial without its metadata
            import serial
            return serial.__version__
        except ImportError:
            return None


def blender_version():
    """Blender's version string inside Blender; bpy's package version (the same) in the venv."""
    bpy = sys.modules.get("bpy")
    if bpy is not None:
        return bpy.app.version_string
    try:
        return importlib.metadata.version("bpy")
    except importlib.metadata.PackageNotFoundError:
        return None


def preferred_device():
    if "bpy" not in sys.modules:   # the venv: no add-on preferences
        return None
    from ..ui import preferences
    prefs = preferences.preferences()
    return prefs.device if prefs else None


def run(args):
    devices = torch_env.probe_devices()
    summary = {
        "blender": blender_version(),
        "torch": torch_env.torch_version(),
        "pyserial": pyserial_version(),
        "dualpose": extension_version(),
        "device": torch_env.chosen_device(preferred_device(), devices),
        "devices": devices,
        "package": paths.ROOT_PACKAGE,
    }
    if not args.json:
        for key, value in summary.items():
            print(f"{key:10s} {value if value is not None else 'missing'}")
    return summary

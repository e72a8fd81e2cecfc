"""`dualpose info`: versions of everything DualPose runs on."""
import importlib.metadata

import bpy

from ..core import paths, torch_env
from ..ui import preferences
from .common import add_json_flag


def add_parser(sub):
    p = sub.add_parser("info", help="print Blender, torch, pyserial and DualPose versions")
    add_json_flag(p)
    p.set_defaults(run=run)


def extension_version():
    import tomllib
    with open(paths.extension_root() / "blender_manifest.toml", "rb") as f:
        return tomllib.load(f)["version"]


def pyserial_version():
    try:
        import serial
        return serial.__version__
    except ImportError:
        try:
            return importlib.metadata.version("pyserial")
        except importlib.metadata.PackageNotFoundError:
            return None


def run(args):
    prefs = preferences.preferences()
    devices = torch_env.available_devices()
    summary = {
        "blender": bpy.app.version_string,
        "torch": torch_env.torch_version(),
        "pyserial": pyserial_version(),
        "dualpose": extension_version(),
        "device": torch_env.chosen_device(prefs.device if prefs else None),
        "devices": devices,
        "package": paths.ROOT_PACKAGE,
    }
    if not args.json:
        for key, value in summary.items():
            print(f"{key:10s} {value if value is not None else 'missing'}")
    return summary

"""Where DualPose keeps user data (torch installs, checkpoints, takes)."""
import pathlib

import bpy

ROOT_PACKAGE = __package__.rpartition(".")[0]


def user_dir(*parts, create=True):
    """The extension's user folder; a Blender data folder when run from a checkout."""
    sub = "/".join(parts)
    if ROOT_PACKAGE.startswith("bl_ext."):
        return pathlib.Path(bpy.utils.extension_path_user(ROOT_PACKAGE, path=sub, create=create))
    path = pathlib.Path(bpy.utils.user_resource("DATAFILES", path="dualpose")) / sub
    if create:
        path.mkdir(parents=True, exist_ok=True)
    return path


def extension_root():
    return pathlib.Path(__file__).resolve().parents[1]


def bundled(*parts):
    """A file shipped inside the extension (checkpoint, take)."""
    return extension_root().joinpath("addon", "data", *parts)


def mocap_dir():
    """The shared mocap folder: $DUALPOSE_MOCAP, or ../shared/mocap beside the extension."""
    import os
    env = os.environ.get("DUALPOSE_MOCAP")
    return pathlib.Path(env) if env else extension_root().parent / "shared" / "mocap"

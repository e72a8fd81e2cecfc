"""Where DualPose keeps user data (torch installs, checkpoints, takes).

No bpy: register() passes the Blender user folder in (``set_user_root``).
"""
import os
import pathlib

ROOT_PACKAGE = __package__.rsplit(".", 2)[0]  # dualpose, or bl_ext.<repo>.dualpose
_user_root = None


def set_user_root(path):
    global _user_root
    _user_root = pathlib.Path(path)


def user_dir(*parts, create=True):
    """A folder under the extension's user folder (bpy.utils.extension_path_user)."""
    if _user_root is None:
        raise RuntimeError("DualPose is not registered: no user folder yet")
    path = _user_root.joinpath(*parts)
    if create:
        path.mkdir(parents=True, exist_ok=True)
    return path


def extension_root():
    return pathlib.Path(__file__).resolve().parents[2]


def bundled(*parts):
    """A file shipped inside the extension (checkpoint, take)."""
    return extension_root().joinpath("addon", "data", *parts)


def mocap_dir():
    """The shared mocap folder: $DUALPOSE_MOCAP, or ../shared/mocap beside the extension."""
    env = os.environ.get("DUALPOSE_MOCAP")
    return pathlib.Path(env) if env else extension_root().parent / "shared" / "mocap"

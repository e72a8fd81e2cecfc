"""Finding PyTorch: the installed one, or one installed into the user folder."""
import importlib.metadata
import importlib.util
import subprocess
import sys

from ...model.errors import DualPoseError
from . import paths

FIX = ("install it from Edit > Preferences > Add-ons > DualPose > Install PyTorch, "
       "or run `.venv/bin/pip install torch` for the command line")


def site_dir(create=True):
    return paths.user_dir("site-packages", create=create)


def add_user_site():
    """Put the user-folder torch install on sys.path (idempotent)."""
    path = str(site_dir(create=False))
    if path not in sys.path and site_dir(create=False).is_dir():
        sys.path.append(path)
        importlib.invalidate_caches()


def torch_version():
    """Version string of the importable torch, or None; does not import it."""
    if importlib.util.find_spec("torch") is None:
        return None
    try:
        return importlib.metadata.version("torch")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def require_torch():
    add_user_site()
    if torch_version() is None:
        raise DualPoseError(f"this needs PyTorch, which is not installed: {FIX}")
    import torch
    return torch


def available_devices():
    """Compute devices torch can use here; cpu always."""
    devices = ["cpu"]
    if torch_version() is None:
        return devices
    import torch
    if torch.cuda.is_available():
        devices.append("cuda")
    if getattr(torch.backends, "mps", None) and torch.backends.mps.is_available():
        devices.append("mps")
    return devices


def chosen_device(preferred=None):
    """The preferred device if usable here, else cuda when present, else cpu."""
    devices = available_devices()
    if preferred in devices:
        return preferred
    return "cuda" if "cuda" in devices else "cpu"


def pip_install_command(target):
    return [sys.executable, "-m", "pip", "install", "--upgrade", "--target", str(target), "torch"]


def start_install():
    """Start pip in a child process (the UI keeps running); returns the Popen."""
    target = site_dir(create=True)
    return subprocess.Popen(pip_install_command(target), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)

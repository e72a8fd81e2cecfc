"""Finding PyTorch: the installed one, or one installed into the user folder."""
import importlib.metadata
import importlib.util
import pathlib
import platform
import subprocess
import sys

from ...model.base.errors import DualPoseError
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


def _torch_build():
    """torch/version.py's fields, read as text: what the installed torch was built for."""
    import ast
    spec = importlib.util.find_spec("torch")
    if spec is None or not spec.submodule_search_locations:
        return {}
    fields = {}
    try:
        text = (pathlib.Path(list(spec.submodule_search_locations)[0]) / "version.py").read_text()
        for node in ast.parse(text).body:
            if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Constant):
                target = node.targets[0] if isinstance(node, ast.Assign) else node.target
                if isinstance(target, ast.Name):
                    fields[target.id] = node.value.value
    except (OSError, SyntaxError):
        return {}
    return fields


def _cuda_gpus():
    """How many GPUs the CUDA driver sees (0 without one): the driver's own count, as torch asks it."""
    import ctypes
    try:
        cuda = ctypes.CDLL("libcuda.so.1" if sys.platform.startswith("linux") else "nvcuda.dll")
    except OSError:
        return 0
    count = ctypes.c_int(0)
    if cuda.cuInit(0) != 0 or cuda.cuDeviceGetCount(ctypes.byref(count)) != 0:
        return 0
    return count.value


def probe_devices():
    """The devices torch can use here, found without importing torch (seconds on a slow disk):
    its build (CUDA or ROCm, from torch/version.py) and the driver's GPU count; MPS on Apple
    silicon. `info` uses it; the real run asks torch itself (available_devices)."""
    if "torch" in sys.modules:   # already paid for: ask torch
        return available_devices()
    devices = ["cpu"]
    build = _torch_build()
    if not build:
        return devices
    if build.get("cuda") and _cuda_gpus() > 0 or build.get("hip") and pathlib.Path("/dev/kfd").exists():
        devices.append("cuda")   # ROCm's torch calls its GPUs cuda too
    if sys.platform == "darwin" and platform.machine() == "arm64":
        devices.append("mps")
    return devices


def chosen_device(preferred=None, devices=None):
    """The preferred device if usable here, else cuda when present, else cpu."""
    devices = available_devices() if devices is None else devices
    if preferred in devices:
        return preferred
    return "cuda" if "cuda" in devices else "cpu"


def pip_install_command(target):
    return [sys.executable, "-m", "pip", "install", "--upgrade", "--target", str(target), "torch"]


def check_online(online_access, overridden=False):
    """Blender's rule for extensions: no download unless online access is allowed
    (bpy.app.online_access, and online_access_override when the command line set it)."""
    if online_access:
        return
    if overridden:
        how = "Blender was started with --offline-mode: start it without that option, or with --online-mode"
    else:
        how = ("turn on Edit > Preferences > System > Network > Allow Online Access (or start Blender "
               "with --online-mode)")
    raise DualPoseError(f"Install PyTorch downloads several GB, but Blender's online access is off: {how}; "
                        "then try again")


def start_install(online_access, overridden=False):
    """Start pip in a child process (the UI keeps running); returns the Popen. Refused, before
    anything runs, when Blender's online access is off."""
    check_online(online_access, overridden)
    target = site_dir(create=True)
    return subprocess.Popen(pip_install_command(target), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)

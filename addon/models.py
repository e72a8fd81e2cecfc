"""Finding and loading checkpoints: the user's, or the bundled one."""
import pathlib

from ..model.errors import DualPoseError
from . import paths, torch_env

BUNDLED = "dualpose-da3.pt"


def bundled_path():
    return paths.bundled(BUNDLED)


def resolve(path=None):
    p = pathlib.Path(path) if path else bundled_path()
    if not p.is_file():
        if path:
            raise DualPoseError(f"checkpoint not found: {p}")
        raise DualPoseError(f"no model: the bundled checkpoint {p.name} is missing; pass --model FILE "
                            "(train one with `dualpose train`)")
    return p


def load_model(path=None, sites=None, device="cpu"):
    torch_env.require_torch()
    from ..model import checkpoint
    model, _ = checkpoint.load(resolve(path), sites=sites, device=device)
    return model

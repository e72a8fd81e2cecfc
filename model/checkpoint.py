"""Checkpoints: plain dicts of tensors and primitives, loaded only with weights_only=True."""
import pathlib

import torch

from . import skeleton
from .errors import DualPoseError
from .posemodel import PoseModel

FORMAT_VERSION = 1
KIND = "dualpose-checkpoint"


def save(path, model, meta=None, optimizer=None, epoch=None):
    ckpt = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "config": dict(model.config),
        "sites": list(model.sites),
        "heading": model.use_heading,
        "skeleton": {"joints": list(skeleton.JOINTS), "parents": list(skeleton.PARENTS),
                     "offsets": [list(o) for o in skeleton.OFFSETS]},
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "meta": dict(meta or {}),
    }
    if optimizer is not None:
        ckpt["optimizer"] = optimizer.state_dict()
        ckpt["epoch"] = epoch
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)   # never leave a half-written checkpoint behind
    return path


def read(path):
    """The raw dict, validated; errors name the problem and the fix."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise DualPoseError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise DualPoseError(f"{path.name} is not a loadable DualPose checkpoint (truncated, tampered or "
                            f"not safe to load: {type(exc).__name__}); train or download it again") from None
    if not isinstance(ckpt, dict) or ckpt.get("kind") != KIND:
        raise DualPoseError(f"{path.name} is not a DualPose checkpoint; make one with `dualpose train`")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise DualPoseError(f"{path.name} has checkpoint format {ckpt.get('format_version')}, this DualPose "
                            f"reads {FORMAT_VERSION}: retrain it or update DualPose")
    if ckpt.get("skeleton", {}).get("joints") != list(skeleton.JOINTS):
        raise DualPoseError(f"{path.name} was trained for a different skeleton; retrain it for this version")
    if len(ckpt["sites"]) != ckpt["config"].get("sensors"):
        raise DualPoseError(f"{path.name}: {len(ckpt['sites'])} sites but a {ckpt['config'].get('sensors')}"
                            "-sensor network; the file is inconsistent, retrain it")
    return ckpt


def load(path, sites=None, device="cpu"):
    """(PoseModel in eval mode, checkpoint dict). `sites`: the bindings it must match."""
    ckpt = read(path)
    if sites is not None and list(sites) != ckpt["sites"]:
        raise DualPoseError(f"the model expects sensors {ckpt['sites']} but the bindings are {list(sites)}: "
                            "bind those sites, or train a model for your layout")
    model = PoseModel(ckpt["config"], ckpt["sites"], heading=ckpt.get("heading", True))
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise DualPoseError(f"{pathlib.Path(path).name}: weights do not fit its config "
                            f"({str(exc).splitlines()[0]}); the file is damaged, retrain it") from None
    from .networks import forget_folds
    forget_folds(model)
    return model.to(device).eval(), ckpt

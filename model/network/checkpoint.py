"""Checkpoints: plain dicts of tensors and primitives, loaded only with weights_only=True."""
import pathlib

import torch

from ..base import skeleton
from ..base.config import ANCHOR_FRAMES, MAX_STEP, SMOOTH
from ..base.constants import FEATURES
from ..base.errors import DualPoseError
from ..synthesis import imu
from .posemodel import PoseModel

FORMAT_VERSION = 1
KIND = "dualpose-checkpoint"


def save(path, model, meta=None, optimizer=None, epoch=None, state=None):
    """``state``: the weights to write instead of the model's own (same keys)."""
    ckpt = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "config": dict(model.config),
        "sites": list(model.sites),
        "heading": model.use_heading,
        "output": {"sensed": model.sensed, "smooth": model.smooth, "anchor": model.anchor,
                   "knee_hinge": model.knee_hinge, "spread": model.spread, "max_step": model.max_step},
        "skeleton": {"joints": list(skeleton.JOINTS), "parents": list(skeleton.PARENTS),
                     "offsets": [list(o) for o in skeleton.OFFSETS]},
        "state_dict": {k: v.detach().cpu() for k, v in (state or model.state_dict()).items()},
        "meta": dict(meta or {}),
    }
    if optimizer is not None:
        ckpt["optimizer"] = optimizer.state_dict()
        ckpt["epoch"] = epoch
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from ..base import files
    return files.save_torch(ckpt, path)   # never a half-written checkpoint; a full disk is named


# Config values a checkpoint may hold (a huge `hidden` would allocate gigabytes before failing).
BOUNDS = {"layers": (1, 12), "sensors": (1, 32), "frames": (1, 600), "features": (FEATURES, FEATURES),
          "joints": (1, 64), "future": (0, 120), "hidden": (1, 4096), "ffn": (1, 16), "tail": (0, 64), "basis": (1, 64),
          "rnn": (1, 4096)}


def _check(path, ckpt):
    """Keys, types and config bounds of a raw checkpoint dict, before any tensor is allocated."""
    missing = [k for k in ("config", "sites", "state_dict") if k not in ckpt]
    if missing:
        raise DualPoseError(f"{path.name} is a damaged DualPose checkpoint: no {', '.join(missing)}; "
                            "train it again with `dualpose train`")
    config, sites, state = ckpt["config"], ckpt["sites"], ckpt["state_dict"]
    if not isinstance(config, dict) or not isinstance(state, dict) or not isinstance(sites, (list, tuple)) \
            or not all(isinstance(x, str) for x in sites):
        raise DualPoseError(f"{path.name} is a damaged DualPose checkpoint (config, sites or weights of the "
                            "wrong type); train it again with `dualpose train`")
    for key, (lo, hi) in BOUNDS.items():
        value = config.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi):
            raise DualPoseError(f"{path.name}: config {key}={value!r} is outside {lo}..{hi}; the file is "
                                "damaged or not made by DualPose, train it again")
    bad = [k for k, v in state.items() if not isinstance(v, torch.Tensor)
           or (v.is_floating_point() and not bool(torch.isfinite(v).all()))]
    if bad:
        raise DualPoseError(f"{path.name} has non-finite (NaN/inf) or missing weights ({bad[0]}"
                            f"{f' and {len(bad) - 1} more' if len(bad) > 1 else ''}): it was saved from a "
                            "diverged training run; train it again")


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
    _check(path, ckpt)
    if ckpt.get("skeleton", {}).get("joints") != list(skeleton.JOINTS):
        raise DualPoseError(f"{path.name} was trained for a different skeleton; retrain it for this version")
    if len(ckpt["sites"]) != ckpt["config"].get("sensors"):
        raise DualPoseError(f"{path.name}: {len(ckpt['sites'])} sites but a {ckpt['config'].get('sensors')}"
                            "-sensor network; the file is inconsistent, retrain it")
    return ckpt


def set_output(path, sensed="decay", smooth=SMOOTH, anchor=ANCHOR_FRAMES, knee_hinge=True, smooth_aligned=True,
               spread=True, max_step=MAX_STEP):
    """Record a checkpoint's output steps (model/output/sensed.py mode and spread, smoothing.OutputFilter
    alpha, alignment and step cap, smoothing.anchor frames, model/output/hinge.py on or off):
    inference-time choices, so training runs without them and they are set on the best file."""
    from ..output import sensed as sensed_steps
    if sensed not in sensed_steps.MODES or not 0.0 < float(smooth) <= 1.0 or not float(anchor) >= 0.0 \
            or not float(max_step) >= 0.0:
        raise DualPoseError(f"output steps: sensed must be one of {sensed_steps.MODES}, smooth in (0, 1], "
                            "anchor >= 0 frames and max_step >= 0")
    ckpt = read(path)
    ckpt["output"] = {"sensed": sensed, "smooth": float(smooth), "anchor": float(anchor),
                      "knee_hinge": bool(knee_hinge), "smooth_aligned": bool(smooth_aligned), "spread": bool(spread),
                      "max_step": float(max_step)}
    from ..base import files
    return files.save_torch(ckpt, pathlib.Path(path))


def load(path, sites=None, device="cpu"):
    """(PoseModel in eval mode, checkpoint dict). `sites`: the bindings it must match."""
    ckpt = read(path)
    if sites is not None and list(sites) != ckpt["sites"]:
        raise DualPoseError(f"the model expects sensors {ckpt['sites']} but the bindings are {list(sites)}: "
                            "bind those sites, or train a model for your layout")
    try:
        model = PoseModel(ckpt["config"], ckpt["sites"], heading=ckpt.get("heading", True))
    except (ValueError, TypeError) as exc:   # an unknown arch, root mode or config key
        raise DualPoseError(f"{pathlib.Path(path).name}: its config is not one this DualPose builds ({exc}); "
                            "the file is damaged or from another version: retrain it") from None
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise DualPoseError(f"{pathlib.Path(path).name}: weights do not fit its config "
                            f"({str(exc).splitlines()[0]}); the file is damaged, retrain it") from None
    # Checkpoints from before the recipe was recorded were trained on Eq. 1 as printed.
    model.synthesis = dict(ckpt.get("meta", {}).get("synthesis") or {**imu.PAPER, "version": 1})
    output = ckpt.get("output") or {}
    model.sensed, model.smooth = output.get("sensed", "off"), float(output.get("smooth", 1.0))
    model.anchor = float(output.get("anchor", 0.0))   # checkpoints from before the anchor: none
    model.knee_hinge = bool(output.get("knee_hinge", False))   # nor the hinge
    model.smooth_aligned = bool(output.get("smooth_aligned", False))   # nor the aligned filter
    model.spread = bool(output.get("spread", False))   # nor the spread correction
    model.max_step = float(output.get("max_step", 0.0))   # nor the filter's step cap
    from .networks import forget_folds
    forget_folds(model)
    return model.to(device).eval(), ckpt

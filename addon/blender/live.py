"""Putting a live run together: predictor, stored calibration, ghost, session and loop.

Shared by the operators and `dualpose live`, so both run the same thing.
"""
import torch

from ...model.base.constants import FUTURE
from ...model.base.errors import DualPoseError
from ...model.network.direct import DirectPredictor
from ..core import protocols
from ..core.calibration import Calibration
from ..core.loop import LiveLoop
from ..core.session import LiveSession
from ..core.take import TakeWriter

GHOST_SUFFIX = " ghost"


DIRECT = "direct"


def predictor_for(sites, model_path=None, device="cpu", direct=False, fast=True):
    """(predictor, description, name): the checkpoint ``model_path``, or the bundled one when
    None; ``direct``: no network, each sensor drives its own segment (DirectPredictor).
    ``name`` is what the live JSON reports: the checkpoint's path, or "direct".
    fast: the folded, incremental predictor (same outputs; streaming.FastStreamingPredictor)."""
    if direct:
        return DirectPredictor(sites), "direct (no network: each sensor drives its own segment)", DIRECT
    from ...model.network import checkpoint
    from ...model.network.streaming import FastStreamingPredictor, StreamingPredictor
    from .sources import resolve
    path = str(resolve(model_path))
    model, ckpt = checkpoint.load(path, sites=list(sites), device=device)
    if fast and ckpt["config"].get("arch") in ("dual", "seq") and device == "cpu":
        predictor = FastStreamingPredictor(model)
    else:
        predictor = StreamingPredictor(model, model.frames)
    predictor.future = ckpt["config"].get("future", FUTURE)
    bundled = "" if model_path else "the bundled "
    what = f"{bundled}model {path} ({ckpt['config'].get('arch')}, {len(ckpt['sites'])} sensors)"
    if isinstance(predictor, FastStreamingPredictor) and not predictor.traced:   # slower: say so
        why = ("its traced graph did not match it" if predictor.incremental
               else "its input normalisation is not the one the per-frame cache reproduces")
        what += f", run op by op ({why})"
    return predictor, what, path


def stored_calibration(obj, sites):
    """The calibration saved on the armature (Object.dualpose), or None."""
    rig = getattr(obj, "dualpose", None) if obj is not None else None
    if rig is None or not rig.calibrated:
        return None
    by_site = {s.site: s for s in rig.sensors}
    if any(site not in by_site for site in sites):
        return None
    heading = torch.tensor(list(rig.heading), dtype=torch.float64).reshape(3, 3)
    mount = torch.stack([torch.tensor(list(by_site[s].calibration), dtype=torch.float64).reshape(3, 3)
                         for s in sites])
    return Calibration(heading.expand(len(sites), 3, 3).clone(), mount, "stored")


def store_calibration(obj, sites, cal):
    """Saves heading (the first sensor's; they differ only after a per-sensor yaw reset) and
    each placed sensor's R_SB on the armature. Sites with no placed sensor are skipped."""
    rig = getattr(obj, "dualpose", None) if obj is not None else None
    if rig is None:
        return False
    by_site = {s.site: s for s in rig.sensors}
    rig.heading = cal.heading[0].reshape(-1).tolist()
    for k, site in enumerate(sites):
        if site in by_site:
            by_site[site].calibration = cal.mount[k].reshape(-1).tolist()
    rig.calibrated = all(site in by_site for site in sites)
    return rig.calibrated


def ghost_object(obj):
    """A wire copy of the armature (same armature data, own pose) for the predicted future."""
    import bpy
    name = obj.name + GHOST_SUFFIX
    ghost = bpy.data.objects.get(name)
    if ghost is None:
        ghost = obj.copy()
        ghost.name = name
        ghost.animation_data_clear()
        for c in obj.users_collection[:1]:
            c.objects.link(ghost)
    ghost.display_type = "WIRE"
    ghost.show_in_front = True
    return ghost


def remove_ghost(obj):
    import bpy
    ghost = bpy.data.objects.get(obj.name + GHOST_SUFFIX) if obj is not None else None
    if ghost is not None:
        bpy.data.objects.remove(ghost, do_unlink=True)


def make_loop(sites, bindings, protocol, obj=None, baud=None, predictor=None, calibration=None, ahead=0,
              ghost=False, take_path=None, **loop_kw):
    """A LiveLoop (not yet started) driving ``obj`` (None: nothing is posed, e.g. benchmarks)."""
    proto = protocols.get(protocol)
    predictor = predictor or DirectPredictor(sites)
    recorder = TakeWriter(take_path, sites, proto.name) if take_path else None
    session = LiveSession(predictor, sites, calibration, ahead=ahead, ghost=ghost, seq_bits=proto.seq_bits,
                          recorder=recorder)
    applier = ghost_applier = None
    if obj is not None:
        from .keying import Applier
        try:
            applier = Applier(obj)
            from .rootkeys import RootKeys
            applier.root_driver = RootKeys(obj, applier)   # live root motion onto the rig
            ghost_applier = Applier(ghost_object(obj)) if ghost else None
        except (DualPoseError, ValueError) as exc:  # BoneMapError is a ValueError
            if recorder is not None:
                recorder.close()
            raise DualPoseError(f"cannot drive '{obj.name}': {exc}") from None
    return LiveLoop(session, bindings, proto.name, baud, applier=applier, ghost=ghost_applier, **loop_kw)

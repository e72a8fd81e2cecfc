"""Root-translation metrics (issue 12) over whole clips: the current-frame output of every
window, fused into a trajectory (model/root/translation.py) and compared with the mocap root.

* translation_mm: per 2 s segment (120 frames, one starting every STRIDE frames), the estimate is aligned to
  the truth at the segment's first frame (position, and heading about Z); the error is the
  world distance between the two roots 120 frames later; the mean over all segments.
* still_translation_mm: the same for a root that stays where it was (the truth's travel).
* foot_skate_mm_s: the mean horizontal speed of the shown foot (midpoint of ankle and ball,
  after the foot lock, model/root/footlock.py) over frame pairs where the truth says that foot is
  in contact; foot_skate_truth_mm_s:
  the same measured on the truth's own feet.
* contact_accuracy / contact_f1: contact probability > 0.5 against the labels.

A clip without root motion (``has_root_motion``: a file with its motion in place) has none of them.
"""
import math

import torch

from ..base import accfilter, fk, stillness
from ..base.constants import RATE, WINDOW
from ..base.heading import heading
from . import contacts, footlock, translation

SEGMENT = 120
STRIDE = 30   # segments start every 0.5 s (overlapping): short mocap walks still give several
STILL = 1e-5   # m: a root that moves less over a whole clip is a file's motion in place, not a person standing


def _yaw(rot):
    """Heading angle (rad) of root rotations [..., 3, 3] (heading.heading's yaw)."""
    h = heading(rot)
    return torch.atan2(h[..., 1, 0], h[..., 0, 0])


@torch.no_grad()
def trajectories(model, clip, batch=256):
    """Per frame from the first full window on: dict of estimated and true root positions
    [T', 3], estimated / true foot midpoints [T', 2, 3], contact probabilities and labels."""
    order = [clip["sites"].index(s) for s in model.sites]
    imu = accfilter.inputs(clip["imu"][:, order].float(), model.acc_lowpass)
    if imu.shape[0] < WINDOW:
        return None
    windows = imu.unfold(0, WINDOW, 1).permute(0, 3, 1, 2)
    local, contact, vel, source = translation.current_outputs(model, windows, batch)
    vel = stillness.zero_at_rest(windows, vel)   # as live and bake --range: at rest, no drift
    first = WINDOW - 1
    true = clip["root"][first:, :3, 3].double()
    true_rot = clip["root"][first:, :3, :3].double()
    est, shown = footlock.fuse_and_lock(local, contact, vel, source, origin=tuple(true[0, :2].tolist()))
    est_feet = (est[:, None, None] + translation.feet_relative(shown)).mean(2)
    _, glob = fk.canonical_fk(clip["rotations"][first:].double())
    true_feet = contacts.foot_points(clip["joints"][first:].double(), None, glob).mean(2)
    labels = clip.get("contact")
    return {"est": est, "true": true, "est_rot": local[:, 0], "true_rot": true_rot, "est_feet": est_feet,
            "true_feet": true_feet, "contact": contact, "labels": None if labels is None else labels[first:].double(),
            "source": source}


def has_root_motion(clip):
    """False for a clip whose file has no root motion: its source says so (``root_motion``: a BVH
    root without position channels) or its root never moves. Its truth stands while the person
    walks, so the root figures would measure the file, not the model."""
    if (clip.get("source") or {}).get("root_motion") is False:
        return False
    root = clip["root"][:, :3, 3].double()
    return bool(root.shape[0] and float((root.amax(0) - root.amin(0)).amax()) > STILL)


def segment_errors(est, true, est_rot, true_rot, segment=SEGMENT, stride=STRIDE):
    """(errors [K] m of the aligned estimate, still errors [K] m), one per 2 s segment."""
    errs, still = [], []
    for s in range(0, est.shape[0] - segment, stride):
        e = s + segment
        turn = float(_yaw(true_rot[s]) - _yaw(est_rot[s]))
        c, si = math.cos(turn), math.sin(turn)
        rz = torch.tensor([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]], dtype=est.dtype)
        aligned = true[s] + rz @ (est[e] - est[s])
        errs.append(float((aligned - true[e]).norm()))
        still.append(float((true[e] - true[s]).norm()))
    return torch.tensor(errs, dtype=torch.float64), torch.tensor(still, dtype=torch.float64)


def skate(feet, labels, fps=RATE):
    """(sum of horizontal speeds m/s, count) over frame pairs in contact for both frames."""
    if labels is None:
        return 0.0, 0
    both = (labels[1:] > 0.5) & (labels[:-1] > 0.5)             # [T-1, 2]
    v = (feet[1:, :, :2] - feet[:-1, :, :2]).norm(dim=-1) * fps
    return float(v[both].sum()), int(both.sum())


def clip_parts(model, clip, segment=SEGMENT):
    """One clip's share of the metrics (None when it is shorter than a window), for ``pool``."""
    tr = trajectories(model, clip)
    if tr is None:
        return None
    e, s = segment_errors(tr["est"], tr["true"], tr["est_rot"], tr["true_rot"], segment)
    a, n = skate(tr["est_feet"], tr["labels"])
    b, _ = skate(tr["true_feet"], tr["labels"])
    counts = (0, 0, 0, 0)
    if tr["labels"] is not None:
        pred, lab = tr["contact"] > 0.5, tr["labels"] > 0.5
        counts = (int((pred & lab).sum()), int((pred & ~lab).sum()), int((~pred & lab).sum()),
                  int((~pred & ~lab).sum()))
    return {"errs": e, "still": s, "skate": (a, b, n), "counts": counts, "source": tr["source"]}


def pool(parts):
    """The metrics above over several clips' ``clip_parts`` (segments and frames pooled)."""
    parts = [p for p in parts if p is not None]
    errs = torch.cat([p["errs"] for p in parts]) if parts else torch.zeros(0)
    still = torch.cat([p["still"] for p in parts]) if parts else torch.zeros(0)
    skate_est, skate_true, pairs = (sum(p["skate"][k] for p in parts) for k in range(3))
    tp, fp, fn, tn = (sum(p["counts"][k] for p in parts) for k in range(4))
    total = tp + fp + fn + tn
    source = parts[-1]["source"] if parts else None
    nan = float("nan")
    return {
        "translation_mm": float(errs.mean()) * 1000 if len(errs) else nan,
        "still_translation_mm": float(still.mean()) * 1000 if len(still) else nan,
        "translation_segments": int(len(errs)),
        "foot_skate_mm_s": skate_est / pairs * 1000 if pairs else nan,
        "foot_skate_truth_mm_s": skate_true / pairs * 1000 if pairs else nan,
        "contact_accuracy": (tp + tn) / total if total else nan,
        "contact_f1": 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else nan,
        "root_source": source or "-",
    }

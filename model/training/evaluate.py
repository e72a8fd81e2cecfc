"""Evaluation over all windows: the figures of Table 1 and the baselines around them.

Errors are root-aligned mean joint position errors (pelvis at the origin) in mm.
"""
import math

import torch

from ..base import fk, skeleton
from ..base.constants import RATE
from ..base.rotations import matrix_from_sixd
from ..network.timing import benchmark_inference
from ..output.smoothing import OutputFilter
from ..root import rootmetrics
from . import data

HORIZONS = (5, 10, 20, 30)
# A pop: a shown frame in which some joint's local rotation turns more than this from the frame
# before (about 2700 deg/s at 60 Hz: no limb turns that fast; the network switching poses does).
POP_DEG = 45.0


def _err(a, b):
    return (a - b).norm(dim=-1)   # [..., J] metres


def _angle(a, b):
    """Geodesic angle between rotation matrices, degrees."""
    cos = ((a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.acos(cos.clamp(-1.0, 1.0)))


@torch.no_grad()
def evaluate(model, clips, batch=256, runs=200, threads=2, groups=True):
    """The metrics over every window of `clips`; with `groups`, also per motion group
    (data.subject_of: one performer or style), from the same pass."""
    rows, recon, truth = _per_window(model, clips, batch)
    report = _summary(rows, recon, truth, torch.ones_like(rows["clip"], dtype=torch.bool))
    report["joints_mm"] = {j: float(v) for j, v in zip(skeleton.JOINTS, rows["joints"].mean(0), strict=True)}
    bench = benchmark_inference(model, len(model.sites), runs=runs, threads=threads)
    report.update(inference_ms=bench["median_ms"], inference_threads=bench["threads"],
                  arch=model.config["arch"], layers=model.config["layers"], sensors=model.config["sensors"])
    moving = [rootmetrics.has_root_motion(c) for c in clips]   # motion in place: no root figures
    parts = [rootmetrics.clip_parts(model, c) if m else None for c, m in zip(clips, moving, strict=True)]
    report.update(rootmetrics.pool(parts))   # root translation (issue 12)
    report["no_root_motion"] = [str(c["source"].get("file", "?")) for c, m in zip(clips, moving, strict=True) if not m]
    if groups:
        report["groups"] = _grouped(rows, recon, truth, clips, data.subject_of)
        kinds = _grouped(rows, recon, truth, clips, data.kind_of)
        for kind, summary in kinds.items():   # root translation and foot skate per kind too
            summary.update(rootmetrics.pool([p for p, c in zip(parts, clips, strict=True)
                                             if data.kind_of(c["source"]) == kind]))
        report["kinds"] = kinds
        report["macro"] = {k: _mean([g[k] for g in kinds.values()]) for k in MACRO}
    return report


# The figures averaged over motion kinds (each kind counts once, whatever its windows).
MACRO = ("reconstruction_mm", "prediction_mm", "zero_velocity_mm", "hold_reconstruction_mm", "jitter",
         "jitter_truth", "pops_per_min", "translation_mm", "foot_skate_mm_s", "foot_skate_truth_mm_s")


def _mean(values):
    """Mean of the finite values (a kind too short for a translation segment has none)."""
    values = [v for v in values if math.isfinite(v)]
    return sum(values) / len(values) if values else float("nan")


def _grouped(rows, recon, truth, clips, key):
    """{group: summary} over the clips ``key(source)`` puts together."""
    names = [key(c["source"]) for c in clips]
    out = {}
    for g in sorted(set(names)):
        mask = torch.isin(rows["clip"], torch.tensor([i for i, n in enumerate(names) if n == g]))
        if mask.any():
            out[g] = _summary(rows, recon, truth, mask)
    return out


def _per_window(model, clips, batch):
    """Per-window errors (mm) in one pass: rows {name: [n] or [n, ...]}, and the reconstructed
    and true joint tracks of each clip (for jitter)."""
    windows = data.Windows(clips, model.sites, stride=1, acc_lowpass=model.acc_lowpass)
    if len(windows) == 0:
        raise ValueError(f"no evaluation windows: clips need at least {data.WINDOW + data.FUTURE} frames at "
                         f"{RATE:g} Hz")
    model.eval()
    rows = {k: [] for k in ("rec", "pred", "hold", "angle", "zero", "const", "joints", "clip", "turn")}
    recon, truth = {}, {}
    smoother, last_clip, last_shown = OutputFilter.of(model), None, None
    for lo in range(0, len(windows), batch):
        ids = list(range(lo, min(lo + batch, len(windows))))
        x, rot, pos, prev = windows.batch(ids)
        out = model(x)
        for i, wid in enumerate(ids):   # the live filter, window after window along each clip
            clip = windows.index[wid][0]
            if clip != last_clip:
                smoother.reset()
                last_clip = clip
            out[i] = smoother(out[i])
        local = matrix_from_sixd(out)
        pred, glob = fk.canonical_fk(local)
        _, true_glob = fk.canonical_fk(rot)
        e = _err(pred, pos) * 1000.0                          # [B, 31, J] mm
        cur = pos[:, :1]
        steps = torch.arange(1, pos.shape[1], dtype=pos.dtype)[None, :, None, None]
        const = cur + steps * (cur - prev[:, None])
        rows["rec"].append(e[:, 0].mean(-1))
        rows["pred"].append(e[:, 1:].mean(-1))                 # [B, 30]: every horizon
        rows["angle"].append(_angle(glob, true_glob).mean((-1, -2)))
        rows["zero"].append(_err(cur, pos[:, 1:]).mean((-1, -2)) * 1000.0)
        rows["const"].append(_err(const, pos[:, 1:]).mean((-1, -2)) * 1000.0)
        rows["hold"].append(_err(pred[:, :1], pos[:, 1:]).mean(-1) * 1000.0)   # [B, 30]
        rows["joints"].append(e[:, 0])
        clip_ids = torch.tensor([windows.index[w][0] for w in ids])
        rows["clip"].append(clip_ids)
        turn, last_shown = turns(local[:, 0], clip_ids, last_shown)
        rows["turn"].append(turn)
        for i, wid in enumerate(ids):
            recon.setdefault(windows.index[wid][0], []).append(pred[i, 0])
            truth.setdefault(windows.index[wid][0], []).append(pos[i, 0])
    return {k: torch.cat(v) for k, v in rows.items()}, recon, truth


def turns(shown, clip_ids, last=None):
    """Each shown frame's largest joint turn (degrees) from the frame before, 0 on a clip's first
    frame: shown [B, J, 3, 3] local rotations in order, clip_ids [B]; ``last`` (clip id, [1, J, 3, 3])
    carries the previous batch's last frame. Returns (turn [B], the new ``last``)."""
    last_clip, before = last or (-1, shown[:1])
    turn = _angle(torch.cat((before, shown[:-1])), shown).amax(-1)
    same = torch.cat((torch.tensor([last_clip]), clip_ids[:-1])) == clip_ids
    return torch.where(same, turn, torch.zeros_like(turn)), (int(clip_ids[-1]), shown[-1:])


def _summary(rows, recon, truth, mask):
    clips = set(rows["clip"][mask].tolist())
    hor, held = rows["pred"][mask].mean(0), rows["hold"][mask].mean(0)   # [30] per horizon
    return {
        "reconstruction_mm": float(rows["rec"][mask].mean()),
        "prediction_mm": float(hor.mean()),
        "horizons_mm": {f"+{h}": float(hor[h - 1]) for h in HORIZONS},
        "std_mm": float(rows["pred"][mask].std()),
        "angle_deg": float(rows["angle"][mask].mean()),
        "jitter": _jitter({c: recon[c] for c in clips}),
        "jitter_truth": _jitter({c: truth[c] for c in clips}),
        "pops_per_min": float((rows["turn"][mask] > POP_DEG).sum()) * RATE * 60.0 / max(int(mask.sum()), 1),
        "zero_velocity_mm": float(rows["zero"][mask].mean()),
        "constant_velocity_mm": float(rows["const"][mask].mean()),
        "hold_reconstruction_mm": float(held.mean()),
        "hold_horizons_mm": {f"+{h}": float(held[h - 1]) for h in HORIZONS},
        # Horizons (1..30) where the forecast is no better than holding its own reconstruction.
        "horizons_not_beating_hold": [k + 1 for k in range(hor.shape[0]) if hor[k] >= held[k]],
        "windows": int(mask.sum()),
    }


def _jitter(recon, fps=RATE):
    """Mean jerk (m/s^3) of the reconstructed joints along each clip, as TransPose reports it."""
    total, count = 0.0, 0
    for seq in recon.values():
        if len(seq) < 4:
            continue
        p = torch.stack(seq)
        jerk = (p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3]) * fps ** 3
        total += float(jerk.norm(dim=-1).sum())
        count += jerk.shape[0] * jerk.shape[1]
    return total / max(count, 1)


def table(report):
    """The report as aligned text lines."""
    rows = [(k, v) for k, v in report.items()
            if k not in ("horizons_mm", "hold_horizons_mm", "joints_mm", "groups", "kinds", "macro", "no_root_motion")]
    rows[2:2] = [(f"horizon {k}", v) for k, v in report["horizons_mm"].items()]
    rows += [(f"macro {k}", v) for k, v in report.get("macro", {}).items()]
    lines = [f"{k:24s} {v:10.2f}" if isinstance(v, float) else f"{k:24s} {v!s:>10}" for k, v in rows]
    if report.get("no_root_motion"):
        lines.append(f"{'no root motion':24s} {len(report['no_root_motion']):10d} clips (motion in place: "
                     "no root figures for them)")
    if report.get("kinds"):
        lines.append(f"{'kind':14s} {'windows':>8s} {'recon':>8s} {'pred':>8s} {'hold':>8s} {'zero-v':>8s} "
                     f"{'jitter':>8s} {'truth':>8s} {'pops/min':>8s} {'transl':>8s}")
        lines += [f"{k:14s} {g['windows']:8d} {g['reconstruction_mm']:8.1f} {g['prediction_mm']:8.1f} "
                  f"{g['hold_reconstruction_mm']:8.1f} {g['zero_velocity_mm']:8.1f} {g['jitter']:8.0f} "
                  f"{g['jitter_truth']:8.0f} {g['pops_per_min']:8.1f} {g['translation_mm']:8.0f}"
                  for k, g in report["kinds"].items()]
    return "\n".join(lines)

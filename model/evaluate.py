"""Evaluation over all windows: the figures of Table 1 and the baselines around them.

Errors are root-aligned mean joint position errors (pelvis at the origin) in mm.
"""
import torch

from . import data, fk, rootmetrics, skeleton
from .bench import benchmark_inference
from .rotations import matrix_from_sixd
from .smoothing import OutputFilter

HORIZONS = (5, 10, 20, 30)


def _err(a, b):
    return (a - b).norm(dim=-1)   # [..., J] metres


def _angle(a, b):
    """Geodesic angle between rotation matrices, degrees."""
    cos = ((a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.acos(cos.clamp(-1.0, 1.0)))


@torch.no_grad()
def evaluate(model, clips, batch=256, runs=200, threads=2, groups=True):
    """The metrics over every window of `clips`; with `groups`, also per motion group
    (data.subject_of: one performer or style) and per joint."""
    report = _evaluate(model, clips, batch)
    bench = benchmark_inference(model, len(model.sites), runs=runs, threads=threads)
    report.update(inference_ms=bench["median_ms"], inference_threads=bench["threads"],
                  arch=model.config["arch"], layers=model.config["layers"], sensors=model.config["sensors"])
    report.update(rootmetrics.evaluate_root(model, clips))   # root translation (issue 12)
    if groups:
        by_group = {}
        for c in clips:
            by_group.setdefault(data.subject_of(c["source"]), []).append(c)
        report["groups"] = {g: {k: v for k, v in _evaluate(model, cs, batch).items() if k != "joints_mm"}
                            for g, cs in sorted(by_group.items())
                            if any(c["imu"].shape[0] >= data.WINDOW + data.FUTURE for c in cs)}
    return report


def _evaluate(model, clips, batch):
    sites = model.sites
    windows = data.Windows(clips, sites, stride=1)
    if len(windows) == 0:
        raise ValueError("no evaluation windows: clips need at least 80 frames at 60 Hz")
    model.eval()
    sums = {k: 0.0 for k in ("rec", "pred", "zero", "const", "hold", "angle")}
    horizon = dict.fromkeys(HORIZONS, 0.0)
    per_joint = 0.0
    errs, recon, truth = [], {}, {}
    smoother, last_clip = OutputFilter(model.smooth), None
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
        mats = matrix_from_sixd(out)
        pred, glob = fk.canonical_fk(mats)
        _, true_glob = fk.canonical_fk(rot)
        e = _err(pred, pos)                                   # [B, 31, J]
        sums["rec"] += float(e[:, 0].mean(-1).sum())
        per_joint = per_joint + e[:, 0].sum(0)
        sums["pred"] += float(e[:, 1:].mean((-1, -2)).sum())
        for h in HORIZONS:
            horizon[h] += float(e[:, h].mean(-1).sum())
        sums["angle"] += float(_angle(glob, true_glob).mean((-1, -2)).sum())
        cur = pos[:, :1]
        sums["zero"] += float(_err(cur, pos[:, 1:]).mean((-1, -2)).sum())
        steps = torch.arange(1, pos.shape[1], dtype=pos.dtype)[None, :, None, None]
        const = cur + steps * (cur - prev[:, None])
        sums["const"] += float(_err(const, pos[:, 1:]).mean((-1, -2)).sum())
        sums["hold"] += float(_err(pred[:, :1], pos[:, 1:]).mean((-1, -2)).sum())
        errs.append(e[:, 1:].mean(-1).flatten())
        for i, wid in enumerate(ids):
            recon.setdefault(windows.index[wid][0], []).append(pred[i, 0])
            truth.setdefault(windows.index[wid][0], []).append(pos[i, 0])
    n = len(windows)
    mm = 1000.0 / n
    return {
        "reconstruction_mm": sums["rec"] * mm,
        "prediction_mm": sums["pred"] * mm,
        "horizons_mm": {f"+{h}": horizon[h] * mm for h in HORIZONS},
        "std_mm": float(torch.cat(errs).std()) * 1000.0,
        "angle_deg": sums["angle"] / n,
        "jitter": _jitter(recon),
        "jitter_truth": _jitter(truth),
        "zero_velocity_mm": sums["zero"] * mm,
        "constant_velocity_mm": sums["const"] * mm,
        "hold_reconstruction_mm": sums["hold"] * mm,
        "joints_mm": {j: float(v) * mm for j, v in zip(skeleton.JOINTS, per_joint, strict=True)},
        "windows": n,
    }


def _jitter(recon, fps=60.0):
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
    rows = [(k, v) for k, v in report.items() if k not in ("horizons_mm", "joints_mm", "groups")]
    rows[2:2] = [(f"horizon {k}", v) for k, v in report["horizons_mm"].items()]
    return "\n".join(f"{k:24s} {v:10.2f}" if isinstance(v, float) else f"{k:24s} {v!s:>10}" for k, v in rows)

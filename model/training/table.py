"""Table 1 and the sensor-scarcity study (§5.1-5.3): every model trained and
evaluated the same way, on validation subjects it never saw."""
import pathlib

from ..base import dataset
from ..base.constants import FUTURE, WINDOW
from ..network import checkpoint
from . import data, evaluate, train

PAPER = {  # Table 1: error mm, std mm, inference ms (V100)
    ("birnn", 2): (78.20, 37.92, 2.23),
    ("seq", 1): (74.97, 31.39, 1.31), ("seq", 3): (71.73, 29.43, 2.75), ("seq", 6): (66.34, 25.75, 5.25),
    ("dual", 1): (70.40, 31.10, 2.03), ("dual", 3): (65.37, 28.27, 5.16), ("dual", 6): (59.21, 25.55, 9.70),
}
TABLE_MODELS = (("birnn", 2, 6), ("seq", 1, 6), ("seq", 3, 6), ("seq", 6, 6),
                ("dual", 1, 6), ("dual", 3, 6), ("dual", 6, 6))
SCARCITY_MODELS = (("birnn", 2, 8), ("birnn", 2, 10), ("birnn", 2, 12))
QUICK = {"epochs": 1, "epoch_windows": 256, "batch": 32}
FULL = {"epochs": 3, "epoch_windows": 4000, "batch": 64}   # about 30 min on 2 CPU cores


def run(data_dirs, out_dir, quick=False, scarcity=True, progress=None, runs=200):
    """Train and evaluate each model; returns rows with measured and paper figures."""
    settings = QUICK if quick else FULL
    out_dir = pathlib.Path(out_dir)
    models = TABLE_MODELS + (SCARCITY_MODELS if scarcity else ())
    rows = []
    for i, (arch, layers, sensors) in enumerate(models):
        name = f"{arch}{layers}-{sensors}"
        path = str(out_dir / f"{name}.pt")
        if progress:
            progress(i, len(models), name)
        summary = train.train(data_dirs, path, arch=arch, layers=1 if arch == "birnn" else layers,
                              sensors=sensors, patience=3, root=False, sensed="off", smooth=1.0, anchor=0.0,
                              knee_hinge=False,
                              val_subjects=None if quick else data.VAL_SUBJECTS,
                              **settings)   # the paper's networks as they are: no heads, no output steps
        model, ckpt = checkpoint.load(path)
        clips = [dataset.load_clip(f) for f in ckpt["meta"]["clips_val"]]
        clips = [c for c in clips if c["imu"].shape[0] >= WINDOW + FUTURE]
        report = evaluate.evaluate(model, clips, runs=runs if not quick else 20, groups=False)
        paper = PAPER.get((arch, layers)) if sensors == 6 else None
        rows.append({"model": name, "arch": arch, "layers": layers, "sensors": sensors,
                     "prediction_mm": report["prediction_mm"], "reconstruction_mm": report["reconstruction_mm"],
                     "std_mm": report["std_mm"], "inference_ms": report["inference_ms"],
                     "zero_velocity_mm": report["zero_velocity_mm"],
                     "hold_reconstruction_mm": report["hold_reconstruction_mm"],
                     "horizons_mm": report["horizons_mm"], "epochs": len(summary["history"]),
                     "train_seconds": summary["seconds"],
                     "paper_error_mm": paper[0] if paper else None, "paper_std_mm": paper[1] if paper else None,
                     "paper_inference_ms": paper[2] if paper else None})
    return {"rows": rows, "settings": settings, "quick": quick}


def format_table(result):
    head = f"{'model':12s} {'pred mm':>8s} {'recon mm':>9s} {'std mm':>7s} {'ms (2 CPU)':>10s} " \
           f"{'paper mm':>9s} {'paper std':>9s} {'paper ms':>9s}"
    lines = [head, "-" * len(head)]
    for r in result["rows"]:
        def p(v):
            return f"{v:9.2f}" if v is not None else f"{'-':>9s}"
        lines.append(f"{r['model']:12s} {r['prediction_mm']:8.1f} {r['reconstruction_mm']:9.1f} {r['std_mm']:7.1f} "
                     f"{r['inference_ms']:10.2f} {p(r['paper_error_mm'])} {p(r['paper_std_mm'])} "
                     f"{p(r['paper_inference_ms'])}")
    return "\n".join(lines)

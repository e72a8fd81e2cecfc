"""Writing synthesized clips as dataset files (docs/dataset.md)."""
import pathlib
import re

import torch

from . import synth

KEYS = ("imu", "sites", "fps", "joints", "rotations", "root", "source", "format_version")


def licence_tag(path):
    return "CC-BY-NC" if "bandai" in str(path).lower() else "CMU"


def clip_name(source):
    stem = pathlib.Path(source.get("file") or source.get("action") or "clip").stem
    parent = pathlib.Path(source.get("file", "")).parent.name
    name = f"{parent}__{stem}" if parent else stem
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def save_clip(clip, out_dir):
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{clip_name(clip['source'])}.pt"
    torch.save({k: clip[k] for k in KEYS}, path)
    return path


def synthesize_to(obj, out_dir, action=None, progress=None, source=None):
    clip = synth.synthesize(obj, action=action, progress=progress, source=source)
    return save_clip(clip, out_dir)

"""Training (Eqs. 25-26): MSE on joint positions through FK, Adam, lr * 0.98^epoch,
early stopping on validation. Runs alone, under torchrun (DDP), or as a child
process of Blender's Train Model operator (addon/cli/train_child.py holds its command line).
"""
import copy
import dataclasses
import math
import os
import pathlib
import random
import subprocess
import time

import torch

from ..base import dataset, files, skeleton
from ..base.constants import FUTURE, WINDOW
from ..base.errors import DualPoseError
from ..network import checkpoint, networks
from ..network.posemodel import PoseModel, feature_stats
from ..output.sensed import sensed_joints
from ..root import translation
from ..synthesis import imu
from . import augment, data
from . import loss as loss_terms
from .recipe import ROT_WEIGHT, Recipe


def pose_loss(out, rot, pos, rot_weight=ROT_WEIGHT, sensed=None):
    """out [B, 31, J, 6]; targets: local rotations [B, 31, J, 3, 3], root-relative positions [B, 31, J, 3].
    sensed: (weight, joints, their true global rotations [B, 31, N, 3, 3]) adds a loss on the
    sensed segments' global rotations, which the sensors measure. The maths of
    ``fk.canonical_fk(matrix_from_sixd(out))`` and mean squared errors, in one autograd node
    (model/training/loss.py)."""
    weight, joints, truth = sensed if sensed is not None else (0.0, None, None)
    terms = loss_terms.pose_terms(out, rot, pos, truth, joints)
    per_joint = out.shape[0] * out.shape[1] * out.shape[2]
    pos_loss = terms[0] / per_joint
    total = pos_loss + rot_weight * (terms[1] / per_joint)
    if sensed is not None:
        total = total + weight * (terms[2] / (out.shape[0] * out.shape[1] * truth.shape[2]))
    return total, pos_loss


STAGES = ("assembly", "forward", "loss", "backward", "optimizer")   # a training step's, in order


def optimizer(params, r):
    """AdamW (weight decay 0: Adam) in torch's fused form where the device has it: one kernel for
    every parameter instead of a dozen ops per tensor, the same update up to rounding."""
    try:
        return torch.optim.AdamW(params, lr=r.lr, weight_decay=r.weight_decay, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.AdamW(params, lr=r.lr, weight_decay=r.weight_decay)


def train_step(r, net, opt, train_set, ids, g, joints, device, mark=None):
    """One training step on windows ``ids``: assemble the augmented batch, forward, the loss,
    backward, the optimiser's step. Returns (loss, its Eq. 25 part) as floats; a loss that is not
    finite is returned before backward, the weights untouched. ``mark(stage)``, when given, is
    called at the end of each of STAGES (``dualpose bench train`` times them)."""
    mark = mark or (lambda stage: None)
    batch = assemble(r, train_set, ids, g, joints)
    mark("assembly")
    x, rot, pos, contact, vel, truth = (t if t is None else t.to(device) for t in batch)
    out = net(x, root=True) if r.root else net(x)
    mark("forward")
    loss, pos_loss = batch_loss(r, out, rot, pos, contact, vel, truth, joints)
    value, pos_value = loss.item(), pos_loss.item()
    mark("loss")
    if not math.isfinite(value):
        return value, pos_value
    opt.zero_grad(set_to_none=True)
    loss.backward()
    mark("backward")
    opt.step()
    mark("optimizer")
    return value, pos_value


def assemble(r, train_set, ids, g, joints):
    """Window assembly: (imu, rot, pos, contact, velocity, sensed truth or None) of windows ``ids``,
    augmented: half mirrored left/right, bodies scaled, sensor noise; ``g`` draws every random
    choice, in the same order as always (mirror, scale, noise)."""
    flip = torch.rand(len(ids), generator=g) < 0.5 if r.mirrored else None   # twice the motion variety
    x, rot, pos, contact, vel, truth = train_set.training_batch(ids, flip, joints if r.sensed_weight else ())
    if r.body_scale:
        x, scaled = augment.scale_bodies(x, vel if r.root else None, g, r.body_scale)
        vel = scaled if r.root else vel
    if r.noise:   # real sensors are noisy and never strapped on exactly
        x = augment.corrupt_windows(x, g)
    return x, rot, pos, contact, vel, truth


def batch_loss(r, out, rot, pos, contact, vel, truth, joints):
    """(loss, its Eq. 25 part) of a forward's output ``out`` (PoseModel's, with root=r.root)."""
    pred = out[0] if r.root else out
    measured = (r.sensed_weight, joints, truth) if r.sensed_weight else None
    loss, pos_loss = pose_loss(pred, rot, pos, r.rot_weight, measured)
    if r.root:   # root-motion heads (issue 12), trained with the pose loss
        loss = loss + translation.root_loss(out[1], out[2], contact, vel)[0]
    return loss, pos_loss


def git_commit():
    try:
        root = str(pathlib.Path(__file__).resolve().parents[2])   # the checkout
        return subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=5).stdout.strip() or None
    except OSError:
        return None


def _dist():
    """(rank, world size), initialising torch.distributed under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        gpu = torch.cuda.is_available() and os.environ.get("DUALPOSE_BACKEND") != "gloo"
        backend = "nccl" if gpu else "gloo"
        torch.distributed.init_process_group(backend)
    return int(os.environ.get("RANK", "0")), world


def train(data_dirs, out, recipe=None, *, device="cpu", resume=None, progress=None, threads=None,
          return_model=False, **choices):
    """Train ``recipe`` (a Recipe; ``choices`` override its fields) on the clips of ``data_dirs``
    and save the best model to ``out`` (``out.last`` after every epoch, for ``resume``)."""
    r = dataclasses.replace(recipe or Recipe(), **choices)
    rank, world = _dist()
    if r.epochs < 1:
        raise DualPoseError(f"epochs={r.epochs}: train at least 1 epoch (an untrained model is never saved)")
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(r.seed)
    random.seed(r.seed)
    sites = list(skeleton.layout(r.sensors))
    files, clips, skipped = _clips(data_dirs, sites)
    synthesis = _one_recipe(clips)
    train_ids, val_ids = data.split_by_subject(clips, seed=r.seed, val_subjects=r.val_subjects)
    train_clips = [clips[i] for i in train_ids]
    train_clips += [augment.time_warp(c, f) for f in r.time_warp for c in train_clips]
    joints = sensed_joints(sites)
    train_set = data.Windows(train_clips, sites, stride=1, pad_short=True, acc_lowpass=r.acc_lowpass,
                             globals_of=joints if r.sensed_weight else ())
    val_set = data.Windows([clips[i] for i in val_ids], sites, stride=5, acc_lowpass=r.acc_lowpass)
    if len(train_set) == 0 or len(val_set) == 0:
        raise DualPoseError("too little data: training and validation each need clips of at least "
                            f"{WINDOW + FUTURE} frames at 60 Hz")
    model, branch = _model(r, sites, train_set, device)
    root = model.config["root"]
    opt = optimizer(model.parameters(), r)  # weight decay 0: Adam
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda e: 0.98 ** e)
    start, best, history = 0, math.inf, []
    # The IMU root branch shares no weight with the pose network, so each keeps its own best
    # epoch: the saved model is the best pose with the best root branch.
    separate_root = getattr(model.net, "root_from_input", False)
    best_root, best_state, root_state = math.inf, None, None
    # Weight averaging (--swa E): from epoch E on, the pose network's weights averaged over
    # epochs compete with the epoch's own for the best validation.
    averaged, swa_model = None, (copy.deepcopy(model) if r.swa else None)
    if resume and os.path.exists(resume):
        ckpt = checkpoint.read(resume)
        model.load_state_dict(ckpt["state_dict"])
        if "optimizer" in ckpt:
            fused = [group.get("fused") for group in opt.param_groups]
            opt.load_state_dict(ckpt["optimizer"])
            for group, was in zip(opt.param_groups, fused, strict=True):   # the saved groups carry their own form
                group["fused"] = was
                for p in group["params"] if was else ():
                    state = opt.state.get(p, {})
                    if "step" in state:   # a fused step reads its count where the weights are
                        state["step"] = state["step"].to(p.device, torch.float32)
        start = int(ckpt.get("epoch", -1)) + 1
        best = ckpt["meta"].get("best_val", math.inf)
        best_root = ckpt["meta"].get("best_root_val", math.inf)
        history = list(ckpt["meta"].get("history", []))
        averaged = ckpt["meta"].get("swa_state")
        if (separate_root or r.swa) and os.path.exists(out):
            best_state = checkpoint.read(out)["state_dict"]
            root_state = _root_state(best_state) if separate_root else None
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda e: 0.98 ** e, last_epoch=start - 1)
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)
    meta = _meta(r, data_dirs, files, clips, train_ids, val_ids, train_set, val_set, synthesis, skipped)
    bad, t0 = 0, time.perf_counter()
    per_epoch = min(r.epoch_windows, len(train_set)) // (r.batch * world)
    for epoch in range(start, r.epochs):
        g = torch.Generator().manual_seed(r.seed * 1000 + epoch)
        order = torch.randperm(len(train_set), generator=g)[: per_epoch * r.batch * world]
        model.train()
        total = 0.0
        for step in range(per_epoch):
            lo = (step * world + rank) * r.batch
            value, pos_value = train_step(r, net, opt, train_set, order[lo:lo + r.batch], g, joints, device)
            if not math.isfinite(value):   # a diverged run is never saved as a model
                raise DualPoseError(f"training diverged: the loss is {value} at epoch {epoch + 1}, step "
                                    f"{step + 1} (check --rot-weight and the data for NaN/inf); nothing saved "
                                    "from this epoch")
            total += pos_value
            if progress and rank == 0:
                progress(epoch, step + 1, per_epoch, total / (step + 1), None)
        sched.step()
        val, root_val = validate_both(model, val_set, device, r.batch, root=bool(root))
        row = {"epoch": epoch, "train": total / max(per_epoch, 1), "val": val,
               "seconds": round(time.perf_counter() - t0, 1)}
        if root_val is not None:
            row["val_root"] = root_val
        history.append(row)
        if progress and rank == 0:
            progress(epoch, per_epoch, per_epoch, total / max(per_epoch, 1), val)
        improved = val < best
        root_improved = separate_root and root_val < best_root
        if improved:
            best = val
            if separate_root or r.swa:
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        if r.swa and epoch + 1 >= r.swa:
            averaged = _average(averaged, model.state_dict(), epoch + 2 - r.swa)
            swa_model.load_state_dict({**model.state_dict(), **averaged})
            row["val_swa"] = validate(swa_model, val_set, device, r.batch)
            if row["val_swa"] < best:
                improved, best = True, row["val_swa"]
                best_state = {k: v.detach().clone() for k, v in swa_model.state_dict().items()}
        if root_improved:
            best_root, root_state = root_val, _root_state(model.state_dict())
        bad = 0 if improved or root_improved else bad + 1
        if rank == 0:
            meta.update(best_val=best, history=history, epochs=epoch + 1)
            if separate_root:
                meta["best_root_val"] = best_root
            checkpoint.save(out + ".last", model, {**meta, "swa_state": averaged} if averaged else meta, opt, epoch)
            if improved or root_improved:   # the best pose epoch's weights, with the best root branch's
                state = {**(best_state or model.state_dict()), **(root_state or {})} \
                    if separate_root or best_state else None
                checkpoint.save(out, model, meta, state=state)
        if bad >= r.patience:
            break
    if rank == 0 and not os.path.exists(out):
        checkpoint.save(out, model, meta)
    if rank == 0 and branch:
        _put_root_branch(out, *branch)
    if rank == 0:
        checkpoint.set_output(out, r.sensed, r.smooth, r.anchor, r.knee_hinge, spread=r.spread, max_step=r.max_step)
    summary = {"out": out, "best_val": best, "history": history, "train_windows": len(train_set),
               "val_windows": len(val_set), "seconds": round(time.perf_counter() - t0, 1), "world": world,
               "skipped": skipped, "short_clips_padded": meta["short_clips_padded"]}
    return (summary, model) if return_model else summary


def _clips(data_dirs, sites):
    """(files, clips, skipped) of the data folders: short clips train with a padded history;
    shorter still, they are skipped and reported."""
    loaded = [(f, dataset.load_clip(f)) for f in data.clip_files(data_dirs)]
    least = data.MIN_HISTORY + FUTURE
    skipped = [{"clip": str(f), "frames": c["imu"].shape[0], "why": f"shorter than {least} frames at 60 Hz"}
               for f, c in loaded if c["imu"].shape[0] < least]
    kept = [(f, c) for f, c in loaded if c["imu"].shape[0] >= least]
    files, clips = [f for f, _ in kept], [c for _, c in kept]   # one list: ids index both
    data.check_sites(clips, sites)
    return files, clips, skipped


def _model(r, sites, train_set, device):
    """(the PoseModel to train, the --root-from branch to put in at the end or None)."""
    mean, std = feature_stats(train_set, sites, heading=r.heading)
    root = r.root or False
    width = {k: v for k, v in (("hidden", r.hidden), ("ffn", r.ffn)) if v is not None}
    branch = _root_branch_of(r.root_from, mean, std) if r.root_from else None   # checked before the work
    if branch:
        width["root_hidden"] = branch[1]["hidden"]
    config = networks.model_config(arch=r.arch, layers=r.layers, sensors=r.sensors, root=root,
                                   acc_lowpass_hz=float(r.acc_lowpass), **width)
    model = PoseModel(config, sites, mean, std, heading=r.heading).to(device)
    networks.set_dropout(model, r.dropout)
    if r.through_output:   # the loss and the validation see the output steps that eval and live apply
        model.sensed, model.anchor, model.knee_hinge, model.spread = r.sensed, r.anchor, r.knee_hinge, r.spread
    return model, branch


def _meta(r, data_dirs, files, clips, train_ids, val_ids, train_set, val_set, synthesis, skipped):
    """The checkpoint's provenance: the data, the split, the recipe's choices."""
    licences = sorted({str(c["source"].get("licence")) for c in clips})
    return {
        "data": [str(d) for d in data_dirs], "clips_train": [str(files[i]) for i in train_ids],
        "clips_val": [str(files[i]) for i in val_ids], "commit": git_commit(), "seed": r.seed,
        "train_windows": len(train_set), "val_windows": len(val_set),
        "licences": licences,
        "attribution": [dataset.ATTRIBUTION[k] for k in licences if k in dataset.ATTRIBUTION],
        "rot_weight": r.rot_weight, "heading": r.heading, "root": bool(r.root), "synthesis": synthesis,
        "skipped": skipped,
        "short_clips_padded": sum(1 for c in clips if c["imu"].shape[0] < WINDOW + FUTURE),
        "augmentation": {"mirror": r.mirrored, "noise": augment.DEFAULTS if r.noise else None,
                         "time_warp": list(r.time_warp), "body_scale": r.body_scale},
        "sensed_weight": r.sensed_weight, "through_output": r.through_output,
        "regularisation": {"dropout": r.dropout, "weight_decay": r.weight_decay, "swa_from_epoch": r.swa},
        "lr": r.lr,
    }


def _one_recipe(clips):
    """The IMU synthesis recipe every clip was made with (clips from before it was recorded
    used Eq. 1 as printed); mixed recipes are an error, since the model would learn both."""
    recipes = {tuple(sorted((c["source"].get("synthesis") or {**imu.PAPER, "version": 1}).items())) for c in clips}
    if len(recipes) > 1:
        raise DualPoseError(f"the clips were synthesized with {len(recipes)} different IMU recipes "
                            f"({sorted(dict(r).get('acc_stencil') for r in recipes)} stencils): synthesize them again "
                            "with one `dualpose synth` version")
    return dict(next(iter(recipes)))


def _average(averaged, state, count):
    """Running mean of the pose network's float weights: ``count`` states including ``state``
    (the root branch keeps its own best epoch, so it is not averaged)."""
    keep = {k: v.detach() for k, v in state.items() if v.is_floating_point() and not k.startswith("net.root_head.")}
    if averaged is None or count <= 1:
        return {k: v.clone() for k, v in keep.items()}
    return {k: averaged[k] + (v - averaged[k]) / count for k, v in keep.items()}


def _root_state(state):
    return {k: v.detach().clone() for k, v in state.items() if k.startswith("net.root_head.")}


def _root_branch_of(path, mean, std):
    """(weights, provenance) of another run's IMU root branch (--root-from). The branch reads the
    window normalised by that run's statistics; where this run's differ, its first (per-frame
    linear) layer takes the difference in, exactly: W z_old + b with z_old = z r + c."""
    ckpt = checkpoint.read(path)
    state = ckpt["state_dict"]
    weights = _root_state(state)
    if ckpt["config"].get("root") != "imu" or not weights:
        raise DualPoseError(f"--root-from {path}: it has no IMU root branch (config root = "
                            f"{ckpt['config'].get('root')!r}): give a checkpoint trained with the branch")
    if state["mean"].shape != mean.shape:
        raise DualPoseError(f"--root-from {path}: it reads {tuple(state['mean'].shape)} inputs (sensors, "
                            f"features), this run {tuple(mean.shape)}: give a run with the same sensors")
    renormalised = not (torch.equal(state["mean"], mean) and torch.equal(state["std"], std))
    if renormalised:
        r = (std / state["std"]).flatten().double()
        c = ((mean - state["mean"]) / state["std"]).flatten().double()
        w, b = weights["net.root_head.embed.weight"].double(), weights["net.root_head.embed.bias"].double()
        weights["net.root_head.embed.weight"] = (w * r).float()
        weights["net.root_head.embed.bias"] = (b + w @ c).float()
    meta = ckpt.get("meta", {})
    return weights, {"from": str(path), "commit": meta.get("commit"), "best_root_val": meta.get("best_root_val"),
                     "renormalised": renormalised,
                     "hidden": ckpt["config"].get("root_hidden") or ckpt["config"]["hidden"],
                     "history": [{"epoch": h["epoch"], "val_root": h.get("val_root")} for h in meta.get("history", [])]}


def _put_root_branch(out, weights, provenance):
    """The saved model with another run's root branch (it shares no weight with the pose network)."""
    ckpt = checkpoint.read(out)
    ckpt["state_dict"].update(weights)
    ckpt["meta"].update(root_branch=provenance, best_root_val=provenance["best_root_val"])
    files.save_torch(ckpt, pathlib.Path(out))


@torch.no_grad()
def validate_root(model, windows, device, batch=256):
    """The root loss (translation.root_loss's weighted total) over validation windows."""
    model.eval()
    total, n = 0.0, 0
    for lo in range(0, len(windows), batch):
        ids = range(lo, min(lo + batch, len(windows)))
        x, _, _, _ = windows.batch(ids)
        contact, vel = windows.root_batch(ids)
        _, p_contact, p_vel = model(x.to(device), root=True)
        total += float(translation.root_loss(p_contact, p_vel, contact.to(device), vel.to(device))[0]) * len(ids)
        n += len(ids)
    return total / max(n, 1)


@torch.no_grad()
def validate(model, windows, device, batch=256):
    """Mean squared joint-position error (m^2) over validation windows (Eq. 25)."""
    return validate_both(model, windows, device, batch)[0]


@torch.no_grad()
def validate_both(model, windows, device, batch=256, root=False):
    """(validate, validate_root or None without ``root``) from one forward per batch: the pose is
    the same with the root heads or without (one trunk pass feeds both), so the figures are the
    two functions' and validation runs the network once instead of twice."""
    model.eval()
    total, total_root, n = 0.0, 0.0, 0
    for lo in range(0, len(windows), batch):
        ids = range(lo, min(lo + batch, len(windows)))
        x, rot, pos, _ = windows.batch(ids)
        if root:
            pred, p_contact, p_vel = model(x.to(device), root=True)
            contact, vel = windows.root_batch(ids)
            total_root += float(translation.root_loss(p_contact, p_vel, contact.to(device), vel.to(device))[0]) \
                * len(ids)
        else:
            pred = model(x.to(device))
        _, pos_loss = pose_loss(pred, rot.to(device), pos.to(device))
        total += float(pos_loss) * x.shape[0]
        n += x.shape[0]
    return total / max(n, 1), (total_root / max(n, 1) if root else None)


def run(args, progress=None):
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise DualPoseError("--device cuda, but torch sees no CUDA GPU: use --device cpu")
    return train(args.data, args.out, Recipe.from_args(args), device=args.device, progress=progress,
                 resume=args.out + ".last" if args.resume else None, threads=args.threads)

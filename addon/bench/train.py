"""`dualpose bench train`: a training step of the bundled recipe, stage by stage, at 1 and 2 threads.

The step is train.train_step itself, the loop's own code (model/training/train.py), timed by a
stage clock (tick.Stages) that marks the end of each of its stages, so a step's stages add up
to the step:

window assembly (the batch gathered, half mirrored, noise) · forward (PoseModel with the root
branch) · loss (6D to rotations, FK, the pose, rotation, sensed and root terms) · backward ·
optimizer (AdamW's step).

The recipe is the bundled model's (docs/benchmarks.md: DA-1, hidden 512, the IMU root branch,
sensed weight 0.3, batch 64, mirror and noise on), on the bundled synthetic take (a real CMU walk
through the project's synthesis, 160 windows) unless ``--data`` names clips; a step's cost does
not depend on which clips. The thread counts take turns, a round of steps each, so load from
other work falls on both alike. ``windows_per_s`` is the batch over the mean step, ``steps_per_s``
one over it.

``fixed_batch`` is the loss of one batch (windows and augmentation fixed by a seed) on the freshly
initialised network, before any step: tests/test_bench_train.py recomputes it with the
straightforward maths and requires the two to agree to 1e-5.

``--baseline COMMIT`` times that commit's training step beside today's (its model/ from
``git archive``, imported under another package name), the same data, weights and windows, the
two taking turns within each thread count: ``speedup`` is its mean step over today's.
"""
import atexit
import importlib
import io
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time

from ...model.base.stats import nearest_rank
from .tick import Stages

RECIPE = {"arch": "dual", "layers": 1, "hidden": 512, "sensed_weight": 0.3, "epoch_windows": 16000, "seed": 0}
FIXED_SEED = 31   # the fixed batch's windows and augmentation


def _clips(data):
    from ...model.base import dataset
    from ...model.training import data as windows
    from ..core import paths
    if not data:
        return [dataset.load_clip(paths.bundled("demo_take.pt"))], "bundled demo_take.pt"
    return [dataset.load_clip(f) for f in windows.clip_files(data)], [str(d) for d in data]


def setup(data=None, batch=64, seed=0, lr=None):
    """(recipe, model, windows, joints, source) of the bench: the bundled recipe's network
    initialised from ``seed`` and its training windows of ``data`` (default: the bundled take)."""
    import torch

    from ...model.base import skeleton
    from ...model.output.sensed import sensed_joints
    from ...model.training import data as windows
    from ...model.training import train
    clips, source = _clips(data)
    r = train.Recipe(**{**RECIPE, "seed": seed}, batch=batch, lr=lr or train.Recipe.lr)
    sites = list(skeleton.layout(r.sensors))
    joints = sensed_joints(sites)
    train_set = windows.Windows(clips, sites, stride=1, pad_short=True, globals_of=joints)
    torch.manual_seed(seed)
    model, _ = train._model(r, sites, train_set, "cpu")
    return r, model, train_set, joints, source


def fixed_batch(r, train_set, batch):
    """(window ids, generator) of the fixed batch: the same on every run."""
    import torch
    g = torch.Generator().manual_seed(FIXED_SEED)
    ids = torch.randperm(len(train_set), generator=g)[:batch]
    return ids, torch.Generator().manual_seed(FIXED_SEED)


def _fixed_loss(r, model, train_set, joints):
    from ...model.training import train
    ids, g = fixed_batch(r, train_set, r.batch)
    model.train()   # the training path, autograd on, as a step computes it
    batch = train.assemble(r, train_set, ids, g, joints)
    loss, pos_loss = train.batch_loss(r, model(batch[0], root=True), *batch[1:], joints)
    model.zero_grad(set_to_none=True)
    return {"windows": ids.tolist(), "seed": FIXED_SEED, "loss": loss.item(), "pos_loss": pos_loss.item()}


class _Current:
    """Today's step: train.train_step."""

    def __init__(self, r, model, train_set, joints):
        import torch

        from ...model.training import train
        self.train, self.r, self.model, self.set, self.joints = train, r, model, train_set, joints
        self.opt = train.optimizer(model.parameters(), r)
        self.g = torch.Generator().manual_seed(r.seed)

    def step(self, ids, mark):
        return self.train.train_step(self.r, self.model, self.opt, self.set, ids, self.g, self.joints, "cpu",
                                     mark=mark)[0]


class _Baseline:
    """A commit's step, as its train loop ran it (``_batch_loss``, zero_grad, backward, step), or
    its ``train_step`` where it has one; the same weights as today's network."""

    def __init__(self, commit, clips, model, batch):
        import torch
        self.commit = commit
        pkg = _import_commit(commit)
        train = importlib.import_module(f"{pkg}.model.training.train")
        data = importlib.import_module(f"{pkg}.model.training.data")
        sensed = importlib.import_module(f"{pkg}.model.output.sensed")
        skeleton = importlib.import_module(f"{pkg}.model.base.skeleton")
        self.r = train.Recipe(**RECIPE, batch=batch)
        self.sites = list(skeleton.layout(self.r.sensors))
        self.joints = sensed.sensed_joints(self.sites)
        try:   # what that commit's train() builds
            self.set = data.Windows(clips, self.sites, stride=1, pad_short=True, globals_of=self.joints)
        except TypeError:
            self.set = data.Windows(clips, self.sites, stride=1, pad_short=True)
        self.model, _ = train._model(self.r, self.sites, self.set, "cpu")
        self.model.load_state_dict(model.state_dict())
        self.opt = train.optimizer(self.model.parameters(), self.r) if hasattr(train, "optimizer") else \
            torch.optim.AdamW(self.model.parameters(), lr=self.r.lr, weight_decay=self.r.weight_decay)
        self.g = torch.Generator().manual_seed(self.r.seed)
        self.train = train

    def step(self, ids, mark):
        if hasattr(self.train, "train_step"):
            return self.train.train_step(self.r, self.model, self.opt, self.set, ids, self.g, self.joints, "cpu",
                                         mark=mark)[0]
        loss, _ = self.train._batch_loss(self.r, self.model, self.set, ids.tolist(), self.g, self.sites, self.joints,
                                         "cpu")
        value = loss.item()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        mark("step")
        return value


def _import_commit(commit):
    """The package name under which ``commit``'s model/ imports (git archive into a temp folder)."""
    from ...model.base.errors import DualPoseError
    root = pathlib.Path(__file__).resolve().parents[2]
    try:
        tar = subprocess.run(["git", "-C", str(root), "archive", commit, "model", "__init__.py"],
                             capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired) as e:
        raise DualPoseError(f"--baseline {commit}: git archive of it failed in {root} "
                            f"({getattr(e, 'stderr', b'') or e}): give a commit of this checkout") from None
    name = "dualpose_baseline_" + "".join(c for c in commit if c.isalnum())
    folder = pathlib.Path(tempfile.mkdtemp(prefix="dualpose-bench-train-"))
    atexit.register(shutil.rmtree, folder, True)   # the imported copy lives until the process ends
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(folder / name, filter="data")
    sys.path.insert(0, str(folder))
    return name


def _stats(xs):
    return {"median": round(statistics.median(xs) * 1e3, 2), "mean": round(statistics.fmean(xs) * 1e3, 2),
            "p90": round(nearest_rank(xs, 90) * 1e3, 2)}


def _rate(steps, batch):
    mean = statistics.fmean(steps)
    return {"step_ms": _stats(steps), "steps_per_s": round(1 / mean, 3), "windows_per_s": round(batch / mean, 1)}


def bench_train(steps=20, threads=(1, 2), data=None, batch=64, lr=None, baseline=None, warmup=3, round_steps=5):
    """{threads: [{threads, step_ms, steps_per_s, windows_per_s, stages, baseline?}], fixed_batch, ...}."""
    import torch

    from ...model.training import train
    from .infer import _peak
    before_threads = torch.get_num_threads()
    peak_before = {n: _peak(n) for n in threads}
    r, model, train_set, joints, source = setup(data, batch, lr=lr)
    fixed = _fixed_loss(r, model, train_set, joints)
    runners = {"current": _Current(r, model, train_set, joints)}
    if baseline:
        runners["baseline"] = _Baseline(baseline, _clips(data)[0], model, batch)
    order = torch.randperm(len(train_set), generator=torch.Generator().manual_seed(0))
    clocks = {(n, k): Stages() for n in threads for k in runners}
    times = {(n, k): [] for n in threads for k in runners}
    cursor = 0

    def ids_at(k):
        lo = (k * batch) % max(len(train_set) - batch + 1, 1)
        return order[lo:lo + batch] if lo + batch <= len(order) else torch.randint(len(train_set), (batch,))

    losses = []
    done = {n: 0 for n in threads}
    t0 = time.perf_counter()
    while min(done.values()) < steps + warmup:
        for n in threads:
            torch.set_num_threads(n)
            keys = list(runners) if (done[n] // round_steps) % 2 == 0 else list(reversed(runners))
            count = min(round_steps, steps + warmup - done[n])
            for key in keys:
                clock = clocks[n, key]
                for j in range(count):
                    keep = done[n] + j >= warmup
                    clock.start()
                    losses.append(runners[key].step(ids_at(cursor + j), clock.mark))
                    seconds = clock.stop(keep)
                    if keep:
                        times[n, key].append(seconds)
            cursor += count
            done[n] += count
    wall = time.perf_counter() - t0
    torch.set_num_threads(before_threads)
    rows = []
    for n in threads:
        row = {"threads": n, **_rate(times[n, "current"], batch), "stages": _stages(clocks[n, "current"])}
        if baseline:
            base = _rate(times[n, "baseline"], batch)
            row["baseline"] = {"commit": baseline, **base,
                               "speedup": round(statistics.fmean(times[n, "baseline"])
                                                / statistics.fmean(times[n, "current"]), 3)}
        rows.append(row)
    peak_after = {n: _peak(n) for n in threads}
    torch.set_num_threads(before_threads)
    return {
        "recipe": {**RECIPE, "batch": batch, "lr": r.lr, "sensors": r.sensors, "root": r.root, "mirrored": r.mirrored,
                   "noise": r.noise, "rot_weight": r.rot_weight},
        "data": {"source": source, "windows": len(train_set)}, "steps": steps, "warmup": warmup,
        "stage_names": list(train.STAGES), "threads": rows,
        "windows_per_s": {str(row["threads"]): row["windows_per_s"] for row in rows},
        "fixed_batch": fixed, "finite": all(v == v and abs(v) != float("inf") for v in losses),
        "seconds": round(wall, 1), "load_average": [round(x, 2) for x in os.getloadavg()],
        "matmul_peak_gflops": {str(n): [round(peak_before[n], 1), round(peak_after[n], 1)] for n in threads},
    }


def _stages(clock):
    from ...model.training import train
    names = [s for s in train.STAGES if any(s in r for r in clock.rounds)]
    total = sum(sum(r.values()) for r in clock.rounds) or 1.0
    out = []
    for name in names:
        xs = [r.get(name, 0.0) for r in clock.rounds]
        out.append({"stage": name, "median_ms": round(statistics.median(xs) * 1e3, 3),
                    "mean_ms": round(statistics.fmean(xs) * 1e3, 3), "share": round(sum(xs) / total, 4)})
    return out

"""`dualpose bench robustness` (issue 32): what real sensors on real people cost, through the live path.

Validation clips (the bundled model's held-out subjects, model/training/data.VAL_SUBJECTS) are played
back to back as one session, each turned to start facing where the one before ended. Their six
sensors' reports (addon/core/sim/perturb.py: the inverse of calibration, as replay makes them) go
through what a live session runs: a 2.5 s calibration hold (calibrated over 2 s, T-pose, heading
from all sensors), the tick assembler and its gap filling, the frame builder, the streaming network
with its output steps and filter, root motion's foot lock (addon/core/session.LiveSession, ghost on
for the forecast), polled every 4 ms as Blender's timer polls it.

Scored on the 60 Hz grid of the clips: at each clip frame the pose on screen (the newest pose whose
newest sample is not later than that frame; a held pose stays on screen) against the truth, with
evaluate.py's own metrics (model/training/evaluate._summary: reconstruction, the forecast, jitter,
pops a minute), per motion kind and their macro mean. Frames before the session's first pose (and
after a yaw reset, before its first pose again) are not scored; the last 30 frames of each clip
are not (their forecast would run past the clip).

Each perturbation alone, beside the clean run (``ROWS``). The heading-drift rows run on the clips
looped to 5 minutes, beside a clean run of the same 5 minutes.
"""
import math
import pathlib
import tempfile
import time

DEFAULT_CLIPS = (   # the validation subjects' kinds: walk, run, kicks, floor, everyday (about 22 s)
    "cmu_daz_przestr/08_04.bvh", "cmu_iclone_cc3/003_01.bvh", "cmu_daz_przestr/09_01.bvh",
    "hdm05_asfamc/HDM_dg_jogLeftCircle4StepsRstart_010_120.amc", "cmu_daz_przestr/10_04.bvh",
    "hdm05_asfamc/HDM_dg_lieDownFloor_011_120.amc", "hdm05_asfamc/HDM_dg_grabHighR_015_120.amc",
)
QUICK_CLIPS = ("cmu_daz_przestr/08_04.bvh", "hdm05_asfamc/HDM_dg_grabHighR_015_120.amc")
HOLD_S = 2.5          # the stream's calibration hold (replay's default)
CAL_HOLD_S = 2.0      # the session's hold (live's default)
POLL_S = 0.004        # Blender's timer
RESET_EVERY_S = 60.0  # the yaw reset: the wearer back in the T-pose for a moment, once a minute
RESET_HOLD_S = 0.7    # of which the session averages 0.5 s (docs/live.md: "half a second")
DRIFT_S = 300.0
LOSS_AT = (3.0, 12.0)   # s into the session's clips where a lost sensor drops out (each alone)
# The bounds on the cost (macro reconstruction, mm), by row name prefix.
BOUNDS = {"calibration: arms 20": 5.0, "placement ": 5.0, "turned 90": 2.0, "drift 5 deg/min, yaw reset": 10.0,
          "body ": 5.0}
# The joints whose positions a site's limb carries (for "the error grows only on that limb").
LIMB = {"left_wrist": ("left_shoulder", "left_elbow", "left_wrist"),
        "right_wrist": ("right_shoulder", "right_elbow", "right_wrist"),
        "left_ankle": ("left_knee", "left_ankle", "left_foot"),
        "right_ankle": ("right_knee", "right_ankle", "right_foot"),
        "head": ("neck", "head"), "pelvis": None}   # the pelvis carries the whole body


def cache_dir():
    from ..core import paths
    try:
        return paths.user_dir("robustness")
    except RuntimeError:   # not registered (the venv's CLI without a user folder)
        d = pathlib.Path(tempfile.gettempdir()) / "dualpose_robustness"
        d.mkdir(parents=True, exist_ok=True)
        return d


def default_files(quick=False):
    from ..core import paths
    return [paths.mocap_dir() / p for p in (QUICK_CLIPS if quick else DEFAULT_CLIPS)]


# --- clips --------------------------------------------------------------------------------------


def rig_record(path):
    """What synthesis needs of one mocap file, sampled once in Blender (torch FK): the bone world
    transforms and the sensors' and joints' bones, so a perturbation synthesizes again without
    Blender (addon/core/sim/perturb.synth). Cached by the file's path, size and time."""
    import torch
    path = pathlib.Path(path)
    st = path.stat()
    key = f"{path.stem}_{abs(hash((str(path.resolve()), st.st_size, int(st.st_mtime)))) % 10**10}.pt"
    cached = cache_dir() / key
    if cached.is_file():
        return torch.load(cached, weights_only=True)
    from ...model.base import dataset
    from ...model.synthesis import synthesis
    from ..blender import animdata, rig, sampling, sensors, sources
    from ..blender.binding import Binding
    obj, fps = sources.armature_from_bvh(path, 6)
    action = animdata.action_of(obj)
    binding = Binding(obj)
    sites, sensor_bones, offsets = sensors.sensor_table(obj)
    joint_bones = [b for b in binding.bones if b]
    names = list(dict.fromkeys(sensor_bones + joint_bones))
    world = sampling.sample_fast(obj, action, names, rig.frame_range(obj, action)).to(torch.float64)
    index = {n: i for i, n in enumerate(names)}
    rec = {"world": world, "fps": float(fps), "sensor_bone": [index[b] for b in sensor_bones],
           "offsets": offsets.to(torch.float64), "joint_bone": [index[b] if b else index[joint_bones[0]]
                                                                for b in binding.bones],
           "mapped": list(binding.mapped), "rest_rot": binding.rest_rot.to(torch.float64),
           "rest_head": binding.rest_head.to(torch.float64),
           "drop_leading": int(synthesis.leading_reference_frames(world)), "sites": list(sites),
           "source": {"file": str(path), "licence": dataset.licence_tag(path)}}
    torch.save(rec, cached)
    return rec


class Program:
    """Clips played back to back: their IMU [T, N, 15] (each turned to start facing where the one
    before ended), the true canonical local rotations [T, J, 3, 3], and per frame its clip."""

    def __init__(self, clips, sites, mounts=None):
        import torch

        from ...model.base import fk
        from ..core.calibration import yaw_of
        from ..core.sim import perturb
        self.clips, self.sites = clips, list(sites)
        imus, rots, ids, yaw = [], [], [], None
        for k, c in enumerate(clips):
            order = [c["sites"].index(s) for s in self.sites]
            imu, rot = c["imu"][:, order].double(), c["rotations"].double()
            if yaw is not None:
                imu, rot = perturb.turned_world(imu, rot, yaw - float(yaw_of(rot[0, 0])))
            yaw = float(yaw_of(rot[-1, 0]))
            imus.append(imu)
            rots.append(rot)
            ids.append(torch.full((imu.shape[0],), k, dtype=torch.long))
        self.imu, self.rot, self.clip = torch.cat(imus), torch.cat(rots), torch.cat(ids)
        self.pos, self.glob = fk.canonical_fk(self.rot)
        self.mounts = mounts
        self.frames = self.imu.shape[0]

    @property
    def seconds(self):
        return self.frames / 60.0

    def looped(self, seconds):
        """The clips again and again until ``seconds`` of them."""
        reps = max(1, math.ceil(seconds * 60 / self.frames))
        return Program(self.clips * reps, self.sites, self.mounts)

    def stream(self, hold_local=None, mount=None, resets=()):
        """The session's readings: the calibration hold (in ``hold_local``, default the T-pose), the
        clips, and at each clip time in ``resets`` a short T-pose hold for a yaw reset."""
        import torch

        from ..core.sim import perturb
        st = perturb.hold_stream(self.sites, HOLD_S, hold_local, mount)
        cuts = [0] + [int(round(t * 60)) for t in resets if 0 < t * 60 < self.frames] + [self.frames]
        ct = torch.arange(self.frames, dtype=torch.float64) / 60.0
        for k in range(len(cuts) - 1):
            if k:
                st = st.cat(perturb.hold_stream(self.sites, RESET_HOLD_S, None, mount))
            lo, hi = cuts[k], cuts[k + 1]
            st = st.cat(perturb.clip_stream(self.imu[lo:hi], mount, clip_time=ct[lo:hi]))
        return st


def load_clips(files, synth_kw=None, records=None):
    """(records, clips): the rig records of ``files`` and their clips synthesized (perturb.synth)."""
    from ..core.sim import perturb
    records = records or [rig_record(f) for f in files]
    return records, [perturb.synth(r, **(synth_kw or {})) for r in records]


def reset_times(stream, resets):
    """The stream times where the yaw-reset holds Program.stream put before clip times ``resets`` begin."""
    import torch
    out = []
    for tr in resets:
        k = int(torch.nonzero(stream.clip_time[:, 0] >= tr - 1e-9)[0])
        out.append(float(stream.time[k - int(round(RESET_HOLD_S * 60)), 0]))
    return out


# --- the live session ----------------------------------------------------------------------------


def run_session(stream, predictor, sites, resets=(), session_cls=None, root_mode="world"):
    """Feed ``stream`` through a LiveSession (the calibration at the start, a yaw reset at each
    stream time in ``resets``; root motion ``root_mode``: "world", live's default, locks the planted
    feet of the shown pose) -> (poses [(clip time, local [J, 3, 3], forecast [30, J, 3, 3])], session)."""
    import torch

    from ..core.protocols import Packet, RawSample
    from ..core.session import LiveSession
    predictor.reset()
    session = (session_cls or LiveSession)(predictor, sites, ghost=True)
    session.root_motion.set_mode(root_mode)
    session.calibrate(now=None, pose="tpose", hold=CAL_HOLD_S, countdown=0.0, heading="mean")
    t, s = stream.time, stream.present
    rows, cols = torch.nonzero(s, as_tuple=True)
    arrival = t[rows, cols]
    order = torch.argsort(arrival, stable=True)
    rows, cols, arrival = rows[order].tolist(), cols[order].tolist(), arrival[order].tolist()
    quat, acc, gyro = stream.quat.tolist(), stream.acc.tolist(), stream.gyro.tolist()
    clip_time = stream.clip_time.tolist()
    when = {}
    packets = []
    for r, c, a in zip(rows, cols, arrival, strict=True):
        packets.append(Packet(c, RawSample(tuple(quat[r][c]), tuple(acc[r][c]), tuple(gyro[r][c])), a))
        when[a] = clip_time[r][c]
    resets = sorted(resets)
    poses, k, now, end = [], 0, arrival[0], arrival[-1] + 0.2
    while now <= end:
        while resets and resets[0] <= now:
            session.calibrate(now=resets.pop(0), pose="tpose", hold=RESET_HOLD_S - 0.2, yaw_only=True)
        lo = k
        while k < len(packets) and packets[k].arrival <= now:
            k += 1
        pose = session.step(now, packets[lo:k])
        if pose is not None:
            session.applied(now, pose)
            poses.append((when.get(pose.time, -1.0), pose.local, pose.ghost))
        now += POLL_S
    return poses, session


def score(program, poses, resets=()):
    """evaluate.py's metrics of what the screen showed at each scored clip frame -> (report, per-frame
    arrays: frame [n], clip time, error per joint [n, J] mm, turn [n] deg). ``resets``: the clip times
    of yaw resets; a frame still showing a pose from before one is not scored (the session's window
    fills again after a calibration)."""
    import torch

    from ...model.base import fk, skeleton
    from ...model.training import data, evaluate
    ct = torch.tensor([p[0] for p in poses], dtype=torch.float64)
    keep = ct >= 0   # a pose from a calibration hold's samples is never on screen for a clip frame
    ct = torch.cummax(ct[keep], 0).values   # jittered sensors: the newest sample's time, never backwards
    local = torch.stack([p[1] for p in poses])[keep].double()
    ghost = torch.stack([p[2] if p[2] is not None else p[1].expand(30, -1, -1, -1) for p in poses])[keep].double()
    finite = bool(torch.isfinite(local).all() and torch.isfinite(ghost).all())
    t = program.frames
    grid = torch.arange(t, dtype=torch.float64) / 60.0
    shown = torch.searchsorted(ct, grid + 1e-6, right=True) - 1      # the newest pose not later than the frame
    future = 30
    clip = program.clip
    last_of_clip = torch.zeros(t, dtype=torch.long)
    for c in clip.unique():
        idx = (clip == c).nonzero().flatten()
        last_of_clip[idx] = int(idx[-1])
    frame = torch.arange(t)
    ok = (shown >= 0) & (frame + future <= last_of_clip)
    shown_c = shown.clamp(min=0)
    for r in resets:   # after a yaw reset the old pose stays on screen until the window fills again
        ok &= ~((ct[shown_c] < r - 1e-9) & (grid >= r - 1e-9))
    stale = (grid - ct[shown_c]) > 0.5 + 1e-6   # the shown pose is older than its own forecast reaches
    idx = frame[ok]
    sh = shown_c[ok]
    pred_pos, pred_glob = fk.canonical_fk(local[sh].float())
    true_pos, true_glob = program.pos[idx].float(), program.glob[idx].float()
    e = (pred_pos - true_pos).norm(dim=-1) * 1000.0
    # the forecast of the pose on screen, from its own clip time
    tp = ct[sh]
    steps = torch.arange(1, future + 1, dtype=torch.float64) / 60.0
    at = (tp[:, None] + steps[None]) * 60.0                        # fractional frames
    i0 = at.floor().long().clamp(0, t - 2)
    w = (at - i0.double()).clamp(0, 1)[..., None, None].float()
    fut_true = program.pos[i0].float() * (1 - w) + program.pos[i0 + 1].float() * w   # [n, 30, J, 3]
    fut_pos, _ = fk.canonical_fk(ghost[sh].float())
    ep = (fut_pos - fut_true).norm(dim=-1) * 1000.0                # [n, 30, J]
    held = (pred_pos[:, None] - fut_true).norm(dim=-1) * 1000.0
    cur = true_pos[:, None]
    prev = program.pos[(idx - 1).clamp(min=0)].float()
    step_n = torch.arange(1, future + 1, dtype=torch.float32)[None, :, None, None]
    fut_grid = program.pos[(idx[:, None] + torch.arange(1, future + 1)[None]).clamp(max=t - 1)].float()
    const = cur + step_n * (cur - prev[:, None])
    turn, _ = evaluate.turns(local[sh].float(), clip[idx])
    rows = {"rec": e.mean(-1), "pred": ep.mean(-1), "hold": held.mean(-1),
            "angle": evaluate._angle(pred_glob, true_glob).mean(-1),
            "zero": (cur - fut_grid).norm(dim=-1).mean((-1, -2)) * 1000.0,
            "const": (const - fut_grid).norm(dim=-1).mean((-1, -2)) * 1000.0,
            "joints": e, "clip": clip[idx], "turn": turn}
    recon, truth = {}, {}
    for i, c in enumerate(clip[idx].tolist()):
        recon.setdefault(c, []).append(pred_pos[i])
        truth.setdefault(c, []).append(true_pos[i])
    mask = torch.ones(len(idx), dtype=torch.bool)
    report = evaluate._summary(rows, recon, truth, mask)
    clips = [{"source": dict(c["source"])} for c in program.clips]
    kinds = evaluate._grouped(rows, recon, truth, clips, data.kind_of)
    report["kinds"] = {k: {m: v[m] for m in ("reconstruction_mm", "prediction_mm", "jitter", "pops_per_min",
                                             "windows")} for k, v in kinds.items()}
    report["macro"] = {m: evaluate._mean([g[m] for g in kinds.values()])
                       for m in ("reconstruction_mm", "prediction_mm", "jitter", "pops_per_min")}
    report["finite"] = finite and all(math.isfinite(v) for v in report["macro"].values())
    report["scored_frames"] = int(len(idx))
    report["held_frames"] = int(stale[ok].sum())      # frames shown a pose held longer than 0.5 s
    report["max_turn_deg"] = float(turn.max()) if len(turn) else 0.0
    report["joints_mm"] = {j: float(v) for j, v in zip(skeleton.JOINTS, e.mean(0), strict=True)}
    return report, {"frame": idx, "error": e, "turn": turn, "time": grid[idx]}


# --- the perturbations ----------------------------------------------------------------------------


def _rows(quick):
    """(name, kind, parameters) of every row, each perturbation alone."""
    from ...model.base import skeleton
    rows = [("clean", "clean", {})]
    for deg in ((10, 20) if not quick else (20,)):
        rows.append((f"calibration: arms {deg} deg low", "hold", {"arms_down_deg": deg}))
    if not quick:
        rows.append(("calibration: 10 deg forward lean", "hold", {"lean_deg": 10}))
        rows.append(("calibration: feet apart (10 deg each leg)", "hold", {"feet_apart_deg": 10}))
    for cm in ((3, -3, 6, -6) if not quick else (6,)):
        rows.append((f"placement {cm:+d} cm along the segment", "along", {"metres": cm / 100}))
    for deg in ((30, 90) if not quick else (90,)):
        rows.append((f"turned {deg} deg about the limb, calibrated", "turn", {"degrees": deg}))
    rows.append(("accelerometer scale +3 %", "acc", {"factor": 1.03}))
    rows.append(("gyro bias 0.02 rad/s", "gyro", {"rad_s": 0.02}))
    sites = skeleton.layout(6) if not quick else ("left_wrist",)
    for site in sites:
        for sec in ((0.5, 3.0) if not quick else (3.0,)):
            rows.append((f"lost {site} for {sec:g} s", "lose", {"site": site, "seconds": sec}))
    for hz in (50, 100):
        rows.append((f"sensors at {hz} Hz, jitter 2 ms (live ticks)", "rate", {"rate": hz}))
        if not quick:
            rows.append((f"sensors at {hz} Hz, jitter 2 ms, host resampled to 60", "rate", {"rate": hz, "to60": True}))
    for pct in ((-15, 15) if not quick else (15,)):
        rows.append((f"body {pct:+d} %", "body", {"scale": 1 + pct / 100}))
    return rows


def _drift_rows(quick):
    rates = (1.0, 5.0) if not quick else (5.0,)
    rows = [("drift: clean, 5 min", "drift", {"rate": 0.0, "reset": False})]
    for r in rates:   # 1 deg/min with a reset: within whatever 5 deg/min with a reset costs
        for reset in ((False, True) if r >= 5.0 else (False,)):
            rows.append((f"drift {r:g} deg/min, " + ("yaw reset each minute" if reset else "no yaw reset"),
                         "drift", {"rate": r, "reset": reset}))
    return rows


def _bound(name):
    return next((b for k, b in BOUNDS.items() if name.startswith(k) or k in name), None)


def _lost_figures(program, base, run, site, sites, starts, seconds):
    """The issue's three checks for a lost sensor, from per-frame errors against the clean run on the
    same frames: the loss window's largest turn, the error growth on the limb and off it, and the
    growth from 0.5 s to 1.5 s after the sensor's return."""
    import torch

    from ...model.base import skeleton
    limb = LIMB.get(site)
    cols = [skeleton.INDEX[j] for j in limb] if limb else list(range(len(skeleton.JOINTS)))
    other = [j for j in range(len(skeleton.JOINTS)) if j not in cols]
    common = {int(f): i for i, f in enumerate(base["frame"].tolist())}
    pair = [(common[int(f)], i) for i, f in enumerate(run["frame"].tolist()) if int(f) in common]
    bi = torch.tensor([p[0] for p in pair])
    ri = torch.tensor([p[1] for p in pair])
    tm = run["time"][ri]
    during = torch.zeros(len(ri), dtype=torch.bool)
    after = torch.zeros(len(ri), dtype=torch.bool)
    turning = torch.zeros(len(ri), dtype=torch.bool)   # the loss, the return and 1.5 s after it
    for s in starts:
        during |= (tm >= s) & (tm < s + seconds)
        after |= (tm >= s + seconds + 0.5) & (tm < s + seconds + 1.5)
        turning |= (tm >= s) & (tm < s + seconds + 1.5)
    d_err = run["error"][ri] - base["error"][bi]      # [n, J] mm

    def mean(mask, js):
        return float(d_err[mask][:, js].mean()) if mask.any() and js else float("nan")
    return {"loss_frames": int(during.sum()), "max_turn_deg_during": float(run["turn"][ri][turning].max())
            if turning.any() else 0.0,
            "clean_max_turn_deg_during": float(base["turn"][bi][turning].max()) if turning.any() else 0.0,
            "limb_growth_mm": mean(during, cols), "other_growth_mm": mean(during, other),
            "after_return_growth_mm": mean(after, list(range(len(skeleton.JOINTS))))}


def bench_robustness(files=None, model=None, quick=False, drift_seconds=None, progress=print, only=None):
    """{"rows": [...], "clips": [...], ...}: every perturbation beside the clean run (module docstring).
    ``only``: run just the rows whose name holds this text (and the clean runs they are measured against)."""
    import torch

    from ...model.base import skeleton
    from ...model.network import checkpoint
    from ...model.network.streaming import FastStreamingPredictor, StreamingPredictor
    from ..core import paths
    from ..core.sim import perturb
    t_start = time.perf_counter()
    torch.set_num_threads(1)   # as live runs the worker
    files = [pathlib.Path(f) for f in (files or default_files(quick))]
    sites = list(skeleton.layout(6))
    path = str(pathlib.Path(model) if model else paths.bundled("dualpose.pt"))
    net, ckpt = checkpoint.load(path, sites=sites)
    predictor = FastStreamingPredictor(net) if ckpt["config"].get("arch") in ("dual", "seq") \
        else StreamingPredictor(net, net.frames)
    predictor.future = ckpt["config"].get("future", 30)
    records, clips = load_clips(files)
    program = Program(clips, sites)
    out = {"model": path, "clips": [str(f) for f in files], "clip_seconds": round(program.seconds, 2),
           "hold_s": HOLD_S, "calibration_hold_s": CAL_HOLD_S, "poll_ms": POLL_S * 1e3, "rows": []}

    def row(name, prog, stream, resets=(), extra=None, clip_resets=(), session_cls=None):
        t0 = time.perf_counter()
        bad = [k for k in ("quat", "acc", "gyro") if not torch.isfinite(getattr(stream, k)).all()]
        if bad:   # the session would drop those samples and hold the sensor: a broken model, not a cost
            raise RuntimeError(f"robustness: {name}: the perturbed stream has non-finite {', '.join(bad)}")
        poses, session = run_session(stream, predictor, sites, resets, session_cls)
        rep, per = score(prog, poses, clip_resets)
        d = session.details()
        r = {"name": name, "reconstruction_mm": rep["macro"]["reconstruction_mm"],
             "prediction_mm": rep["macro"]["prediction_mm"], "pops_per_min": rep["macro"]["pops_per_min"],
             "jitter": rep["macro"]["jitter"], "all_reconstruction_mm": rep["reconstruction_mm"],
             "all_prediction_mm": rep["prediction_mm"], "kinds": rep["kinds"], "finite": rep["finite"],
             "scored_frames": rep["scored_frames"], "held_frames": rep["held_frames"],
             "max_turn_deg": rep["max_turn_deg"], "joints_mm": rep["joints_mm"],
             "ticks": d["ticks"], "filled": d["filled"], "unfilled": d["unfilled"], "driven": d["driven"],
             "gaps": d["gaps"],
             "resampled": d["resampled"], "calibrated": session.calibrated, "failure": session.failure,
             "seconds": round(time.perf_counter() - t0, 1), **(extra or {})}
        out["rows"].append(r)
        if progress:
            progress(f"robustness: {name}: {r['reconstruction_mm']:.1f} / {r['prediction_mm']:.1f} mm "
                     f"({r['seconds']:.0f} s)")
        return r, per

    base_per = None
    for name, kind, p in _rows(quick):
        if only and kind != "clean" and only not in name:
            continue
        extra = {}
        if kind == "clean":
            _, base_per = row(name, program, program.stream())
            continue
        if kind == "hold":
            st = program.stream(hold_local=perturb.held_pose_locals("tpose", **p))
        elif kind == "along":
            offs = [perturb.moved_along(r, p["metres"]) for r in records]
            moved = [perturb.synth(r, offsets=o) for r, o in zip(records, offs, strict=True)]
            prog = Program(moved, sites)
            row(name, program, prog.stream())
            continue
        elif kind == "turn":
            turned = [perturb.turned_about_limb(r, p["degrees"]) for r in records]
            moved = [perturb.synth(r, offsets=o) for r, (o, _) in zip(records, turned, strict=True)]
            mount = turned[0][1]   # every clip's sites in layout order: the same turn per site
            st = Program(moved, sites).stream(mount=mount)
            row(name, program, st)
            continue
        elif kind == "acc":
            st = perturb.acc_scale(program.stream(), p["factor"])
        elif kind == "gyro":
            st = perturb.gyro_bias(program.stream(), p["rad_s"])
        elif kind == "lose":
            st = program.stream()
            k = sites.index(p["site"])
            starts = [s for s in LOSS_AT if s + p["seconds"] + 1.5 < program.seconds] or [1.0]
            for s0 in starts:
                st = perturb.lose(st, k, s0, p["seconds"])
            r, per = row(name, program, st)
            r.update(_lost_figures(program, base_per, per, p["site"], sites, starts, p["seconds"]), loss_at=starts)
            continue
        elif kind == "rate":
            st = perturb.at_rate(program.stream(), p["rate"], jitter_ms=2.0, seed=1)
            if p.get("to60"):
                st = perturb.to_rate(st)
        elif kind == "body":
            scaled = [perturb.synth(r, scale=p["scale"]) for r in records]
            row(name, program, Program(scaled, sites).stream())
            continue
        row(name, program, st, extra=extra)
    drifting = not only or any(only in n for n, _, _ in _drift_rows(quick))
    long_s = drift_seconds or (DRIFT_S if not quick else 30.0)
    loop = program.looped(long_s)
    out["drift_seconds"] = round(loop.seconds, 1)
    resets = [t for t in torch.arange(1, int(loop.seconds // RESET_EVERY_S) + 1).double().mul(RESET_EVERY_S).tolist()
              if t < loop.seconds] if not quick else [loop.seconds / 2]
    out["reset_every_s"] = RESET_EVERY_S if not quick else loop.seconds / 2
    for name, _, p in _drift_rows(quick):
        if not drifting or (only and only not in name and p["rate"]):
            continue
        st = loop.stream(resets=resets if p["reset"] else ())
        when = reset_times(st, resets) if p["reset"] else []
        if p["rate"]:
            st = perturb.drift(st, p["rate"])
        row(name, loop, st, resets=when, clip_resets=resets if p["reset"] else ())
    base = {r["name"]: r for r in out["rows"]}
    for r in out["rows"]:
        ref = base.get("drift: clean, 5 min" if r["name"].startswith("drift") else "clean")
        r["cost_mm"] = r["reconstruction_mm"] - ref["reconstruction_mm"]
        r["prediction_cost_mm"] = r["prediction_mm"] - ref["prediction_mm"]
        r["bound_mm"] = _bound(r["name"])
        r["over"] = None if r["bound_mm"] is None else bool(abs(r["cost_mm"]) > r["bound_mm"])
    out["seconds"] = round(time.perf_counter() - t_start, 1)
    out["all_finite"] = all(r["finite"] for r in out["rows"])
    return out


def table(out):
    """The rows as aligned text: macro reconstruction and prediction (mm), their cost against the clean
    run, pops a minute, jitter (m/s³), the bound."""
    lines = [f"{'perturbation':58s} {'recon':>7s} {'cost':>7s} {'pred':>7s} {'cost':>7s} {'pops/min':>8s} "
             f"{'jitter':>7s} {'bound':>6s}"]
    for r in out["rows"]:
        b = "" if r["bound_mm"] is None else f"{r['bound_mm']:g}" + (" over" if r["over"] else " ok")
        lines.append(f"{r['name']:58s} {r['reconstruction_mm']:7.1f} {r['cost_mm']:+7.1f} {r['prediction_mm']:7.1f} "
                     f"{r['prediction_cost_mm']:+7.1f} {r['pops_per_min']:8.1f} {r['jitter']:7.0f} {b:>6s}")
        if "limb_growth_mm" in r:
            lines.append(f"{'':4s}limb +{r['limb_growth_mm']:.1f} mm, elsewhere {r['other_growth_mm']:+.1f} mm during; "
                         f"{r['after_return_growth_mm']:+.1f} mm 0.5-1.5 s after return; largest turn "
                         f"{r['max_turn_deg_during']:.0f} deg (clean {r['clean_max_turn_deg_during']:.0f})")
    return "\n".join(lines)

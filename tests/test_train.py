"""Training on real mocap: the validation loss falls, resume works, DDP stays in sync."""
import copy
import json
import os
import pathlib
import subprocess
import sys

import pytest
import torch
from dualpose.model.base import dataset
from dualpose.model.network import checkpoint
from dualpose.model.network.posemodel import PoseModel, feature_stats
from dualpose.model.training import data, train

CLIPS = ["cmu_cgspeed_mb/02_01.bvh", "cmu_iclone_cc3/002_02.bvh", "cmu_daz_przestr/08_01.bvh",
         "cmu_daz_przestr/08_02.bvh", "cmu_iclone_cc3/005_01.bvh", "cmu_iclone_cc3/005_02.bvh"]


@pytest.fixture(scope="module")
def clips_dir(tmp_path_factory, mocap):
    import bpy
    import dualpose
    from dualpose.addon.blender import mocap as mocap_io
    from dualpose.addon.blender import sensors, synth
    from dualpose.model.base import dataset
    dualpose.register()
    out = tmp_path_factory.mktemp("clips")
    try:
        for rel in CLIPS:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            obj, fps = mocap_io.import_bvh(mocap / rel)
            sensors.place(obj, 6)
            dataset.save_clip(synth.synthesize(obj, fps=fps, source={"file": rel, "licence": "CMU"}), out)
    finally:
        dualpose.unregister()
    return out


def test_split_keeps_subjects_and_both_copies_of_02_01_together():
    clips = [{"source": {"file": f}, "imu": torch.zeros(100, 6, 15)} for f in
             ("a/02_01.bvh", "b/002_01.bvh", "a/02_02.bvh", "c/08_01.bvh", "c/08_02.bvh", "d/salsa_04.bvh",
              "d/salsa_06.bvh", "e/13_01.bvh", "e/13_02.bvh", "f/09_01.bvh")]
    for seed in range(5):
        tr, va = data.split_by_subject(clips, seed=seed)
        side = {i: i in va for i in range(len(clips))}
        assert side[0] == side[1] == side[2]          # subject 2, both rigs
        assert side[3] == side[4] and side[5] == side[6] and side[7] == side[8]
        assert set(tr) | set(va) == set(range(len(clips))) and not set(tr) & set(va)


@pytest.mark.slow
def test_short_training_lowers_validation_loss(clips_dir, tmp_path):
    torch.manual_seed(0)
    clips = [dataset.load_clip(f) for f in data.clip_files([clips_dir])]
    clips = [c for c in clips if c["imu"].shape[0] >= data.WINDOW + data.FUTURE]
    tr, va = data.split_by_subject(clips)
    sites = clips[0]["sites"]
    train_set = data.Windows([clips[i] for i in tr], sites)
    val_set = data.Windows([clips[i] for i in va], sites, stride=5)
    from dualpose.model.network import networks
    mean, std = feature_stats(train_set, sites)
    untrained = PoseModel(networks.model_config(arch="dual", layers=1), sites, mean, std)
    before = train.validate(untrained, val_set, "cpu")
    assert len(val_set) > 10 and before > 0
    out = str(tmp_path / "m.pt")
    summary = train.train([clips_dir], out, arch="dual", layers=1, epochs=2, batch=32, epoch_windows=1500)
    assert summary["best_val"] < 0.8 * before
    model, ckpt = checkpoint.load(out)
    assert ckpt["meta"]["clips_val"] and set(ckpt["meta"]["clips_val"]).isdisjoint(ckpt["meta"]["clips_train"])
    # Resume continues from the last epoch instead of starting over.
    again = train.train([clips_dir], out, arch="dual", layers=1, epochs=3, batch=32, epoch_windows=1500,
                        resume=out + ".last")
    assert [h["epoch"] for h in again["history"]] == [0, 1, 2]
    # The IMU root branch shares no weight with the pose net: the saved model carries the pose of
    # the best pose epoch and the branch of the best root epoch (its validation loss, recomputed).
    model, ckpt = checkpoint.load(out)
    history = ckpt["meta"]["history"]
    assert model.config["root"] == "imu" and len(history) == 3
    assert ckpt["meta"]["best_root_val"] == min(h["val_root"] for h in history)
    assert ckpt["meta"]["best_val"] == min(h["val"] for h in history)
    val_set = data.Windows([clips[i] for i in va], sites, stride=5)
    assert abs(train.validate_root(model, val_set, "cpu") - ckpt["meta"]["best_root_val"]) < 1e-5
    model.sensed, model.anchor, model.knee_hinge = "off", 0.0, False   # training validates the raw network
    assert abs(train.validate(model, val_set, "cpu") - ckpt["meta"]["best_val"]) < 1e-6


@pytest.mark.slow
def test_weight_averaging_competes_for_the_best_epoch(clips_dir, tmp_path):
    """--swa 1: each epoch also validates the running mean of the pose weights so far; the
    first mean is the epoch itself; the saved pose is whichever validated best, and a resumed
    run goes on averaging from the saved mean."""
    out = str(tmp_path / "m.pt")
    kw = dict(arch="dual", layers=1, batch=32, epoch_windows=600, patience=5, swa=1)
    train.train([clips_dir], out, epochs=2, **kw)
    train.train([clips_dir], out, epochs=3, resume=out + ".last", **kw)
    model, ckpt = checkpoint.load(out)
    history = ckpt["meta"]["history"]
    assert [h["epoch"] for h in history] == [0, 1, 2] and all("val_swa" in h for h in history)
    assert abs(history[0]["val_swa"] - history[0]["val"]) < 1e-9
    assert ckpt["meta"]["best_val"] == min(min(h["val"], h["val_swa"]) for h in history)
    last = torch.load(out + ".last", weights_only=True)["meta"]["swa_state"]
    net = next(k for k in last if k.startswith("net.blocks."))
    assert not any(k.startswith("net.root_head.") for k in last)
    clips = [dataset.load_clip(f) for f in data.clip_files([clips_dir])]
    clips = [c for c in clips if c["imu"].shape[0] >= data.WINDOW + data.FUTURE]
    _, va = data.split_by_subject(clips)
    val_set = data.Windows([clips[i] for i in va], clips[0]["sites"], stride=5)
    model.sensed, model.anchor, model.knee_hinge = "off", 0.0, False
    assert abs(train.validate(model, val_set, "cpu") - ckpt["meta"]["best_val"]) < 1e-6
    # The stored mean is the state whose validation was recorded (recomputed here), and the saved
    # pose is that mean exactly when it validated best: both hold whichever epoch won.
    mean = copy.deepcopy(model)
    mean.load_state_dict({**model.state_dict(), **last})
    assert abs(train.validate(mean, val_set, "cpu") - history[2]["val_swa"]) < 1e-6
    saved_is_mean = torch.allclose(model.state_dict()[net], last[net])
    assert saved_is_mean == (ckpt["meta"]["best_val"] == history[2]["val_swa"]), (saved_is_mean, history)


def test_sensed_rotation_loss_by_hand():
    # The output is the truth except the pelvis, turned by 30 degrees about z: every sensed
    # segment hangs below it, so each global rotation is off by the same turn, and
    # |Rz(a) G - G|_F^2 = |Rz(a) - I|_F^2 = 4 (1 - cos a) for each of them.
    from dualpose.model.base import fk, skeleton
    from dualpose.model.base.rotations import matrix_from_axis_angle, sixd_from_matrix
    from dualpose.model.output.sensed import sensed_joints
    j = len(skeleton.PARENTS)
    rot = matrix_from_axis_angle(torch.randn(2, 31, j, 3) * 0.3)
    pos, glob = fk.canonical_fk(rot)
    joints = sensed_joints(skeleton.layout(6))
    turned = rot.clone()
    turned[:, :, 0] = matrix_from_axis_angle(torch.tensor([0.0, 0.0, torch.pi / 6])) @ rot[:, :, 0]
    out = sixd_from_matrix(turned)
    plain, pos_loss = train.pose_loss(out, rot, pos, rot_weight=0.0)
    measured = (0.5, joints, glob[..., joints, :, :])
    with_sensed, same_pos = train.pose_loss(out, rot, pos, rot_weight=0.0, sensed=measured)
    assert torch.allclose(with_sensed - plain, torch.tensor(0.5 * 4 * (1 - 3 ** 0.5 / 2)), atol=1e-5)
    assert torch.equal(pos_loss, same_pos) and plain > 0
    exact, _ = train.pose_loss(sixd_from_matrix(rot), rot, pos, sensed=measured)
    assert exact < 1e-10


DDP_SCRIPT = """
import json, os, sys, torch, torch.distributed as dist
from dualpose.model.training import train
out, clips = sys.argv[1], sys.argv[2]
summary, model = train.train([clips], out, arch="seq", layers=1, epochs=2, batch=16, epoch_windows=640,
                             return_model=True)
flat = torch.cat([p.detach().flatten() for p in model.parameters()])
rank = dist.get_rank()
gathered = [torch.zeros_like(flat) for _ in range(dist.get_world_size())]
dist.all_gather(gathered, flat)
if rank == 0:
    print(json.dumps({"same": bool(torch.equal(gathered[0], gathered[1])), "world": summary["world"],
                      "history": summary["history"]}))
dist.barrier()
sys.stdout.flush()
os._exit(0)   # gloo's teardown can abort at interpreter exit (SIGABRT); the result is already out
"""


@pytest.mark.slow
def test_ddp_two_gloo_processes_stay_in_sync(clips_dir, tmp_path):
    script = tmp_path / "ddp.py"
    script.write_text(DDP_SCRIPT)
    torchrun = pathlib.Path(sys.executable).parent / "torchrun"
    env = dict(os.environ, DUALPOSE_BACKEND="gloo", OMP_NUM_THREADS="1")
    proc = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node", "2", str(script),
                           str(tmp_path / "ddp.pt"), str(clips_dir)], capture_output=True, text=True,
                          timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1])
    assert result["world"] == 2 and result["same"]
    assert result["history"][-1]["train"] < result["history"][0]["train"] * 1.05
    # Deterministic (seeded, gloo): the second epoch's validation loss is about half the first's
    # (0.0107 against 0.0208); one that learned nothing would stay near the first.
    assert result["history"][-1]["val"] < 0.9 * result["history"][0]["val"], result["history"]


@pytest.mark.slow
def test_training_through_the_output_steps_validates_what_eval_sees(clips_dir, tmp_path):
    """--through-output: the loss and the validation see the sensed step, the anchor and the knee
    hinge, so the best epoch is chosen on the output eval measures (the raw network's differs)."""
    out = str(tmp_path / "m.pt")
    train.train([clips_dir], out, arch="dual", layers=1, epochs=1, batch=32, epoch_windows=600,
                through_output=True)
    model, ckpt = checkpoint.load(out)
    assert ckpt["meta"]["through_output"] and model.sensed == "decay" and model.knee_hinge
    clips = [dataset.load_clip(f) for f in ckpt["meta"]["clips_val"]]
    val_set = data.Windows(clips, model.sites, stride=5)
    assert abs(train.validate(model, val_set, "cpu") - ckpt["meta"]["best_val"]) < 1e-6
    model.sensed, model.anchor, model.knee_hinge = "off", 0.0, False
    assert abs(train.validate(model, val_set, "cpu") - ckpt["meta"]["best_val"]) > 1e-6


@pytest.mark.slow
def test_root_branch_from_another_run(clips_dir, tmp_path):
    """--root-from: the saved model keeps the other run's IMU root branch (with where it came
    from) and this run's pose; a checkpoint without the branch is refused before training."""
    from dualpose.model.base.errors import DualPoseError
    kw = dict(arch="dual", layers=1, epochs=1, batch=32, epoch_windows=300)
    donor, out = str(tmp_path / "donor.pt"), str(tmp_path / "m.pt")
    train.train([clips_dir], donor, seed=1, **kw)
    train.train([clips_dir], out, seed=0, root_from=donor, **kw)
    got, given = torch.load(out, weights_only=True), torch.load(donor, weights_only=True)
    branch = [k for k in given["state_dict"] if k.startswith("net.root_head.")]
    assert branch and all(torch.equal(got["state_dict"][k], given["state_dict"][k]) for k in branch)
    pose = next(k for k in got["state_dict"] if k.startswith("net.") and k not in branch and "weight" in k)
    assert not torch.equal(got["state_dict"][pose], given["state_dict"][pose])   # this run's own pose
    assert got["meta"]["root_branch"]["from"] == donor
    assert got["meta"]["best_root_val"] == given["meta"]["best_root_val"]
    checkpoint.load(out)
    plain = str(tmp_path / "plain.pt")
    train.train([clips_dir], plain, root=False, **kw)
    with pytest.raises(DualPoseError, match="no IMU root branch"):
        train.train([clips_dir], str(tmp_path / "x.pt"), root_from=plain, **kw)
    # Another run's statistics: the branch's first layer absorbs the difference, so the kept
    # branch gives the donor's root outputs on the same raw windows.
    donor_ckpt = torch.load(donor, weights_only=True)
    donor_ckpt["state_dict"]["mean"] += 0.3
    donor_ckpt["state_dict"]["std"] *= 1.7
    other = str(tmp_path / "other.pt")
    torch.save(donor_ckpt, other)
    moved = str(tmp_path / "moved.pt")
    train.train([clips_dir], moved, seed=0, root_from=other, **kw)
    assert torch.load(moved, weights_only=True)["meta"]["root_branch"]["renormalised"]
    x = torch.randn(3, 50, 6, 15)
    (a, _), (b, _) = checkpoint.load(moved), checkpoint.load(other)
    with torch.no_grad():
        assert torch.allclose(a.forward_root(x)[2], b.forward_root(x)[2], atol=1e-4)
        assert torch.allclose(a.forward_root(x)[1], b.forward_root(x)[1], atol=1e-5)


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
def test_eval_an_anchor_that_never_lets_go_ties_holding_its_reconstruction(clips_dir):
    from dualpose.addon.core import paths
    from dualpose.model.training import evaluate
    model, _ = checkpoint.load(paths.bundled("dualpose.pt"))
    clips = [dataset.load_clip(f) for f in data.clip_files([clips_dir])]
    r = evaluate.evaluate(model, clips, runs=1, groups=False)
    # An anchor that never lets go: every forecast frame is the current one (the aligned filter
    # shifts frames that are all equal), so the forecast ties the hold at every horizon (to
    # float rounding), where the network's own forecast differs from it.
    model.anchor = 1e9
    tied = evaluate.evaluate(model, clips, runs=1, groups=False)
    assert abs(tied["prediction_mm"] - tied["hold_reconstruction_mm"]) < 1e-3
    assert all(abs(v - tied["hold_horizons_mm"][h]) < 1e-3 for h, v in tied["horizons_mm"].items())
    assert abs(r["prediction_mm"] - r["hold_reconstruction_mm"]) > 1.0


def test_eval_summary_lists_the_horizons_where_holding_wins():
    """Four windows whose forecast error at horizon h is 9 + h mm (give or take, by window) against
    24 mm for holding the reconstruction: holding wins from +15 on, a tie (+15) counting as a win."""
    from dualpose.model.training import evaluate
    spread = torch.tensor([-1.0, 1.0, -2.0, 2.0])[:, None]
    pred = 10.0 + torch.arange(30.0)[None] + spread   # [4 windows, 30 horizons]
    zeros = torch.zeros(4)
    rows = {"pred": pred, "hold": torch.full((4, 30), 24.0) - spread, "rec": torch.tensor([1.0, 2.0, 3.0, 6.0]),
            "angle": zeros, "zero": zeros, "const": zeros, "turn": zeros, "clip": torch.zeros(4, dtype=torch.long)}
    frames = {0: [torch.zeros(22, 3)] * 4}
    r = evaluate._summary(rows, frames, frames, torch.ones(4, dtype=torch.bool))
    assert r["horizons_not_beating_hold"] == list(range(15, 31))
    assert r["horizons_mm"] == {"+5": 14.0, "+10": 19.0, "+20": 29.0, "+30": 39.0}
    assert r["hold_horizons_mm"] == {f"+{h}": 24.0 for h in (5, 10, 20, 30)}
    assert r["prediction_mm"] == pytest.approx(24.5) and r["reconstruction_mm"] == 3.0 and r["windows"] == 4


@pytest.mark.slow
def test_width_options_are_recorded_and_a_kept_branch_keeps_its_width(clips_dir, tmp_path):
    kw = dict(arch="dual", layers=1, epochs=1, batch=32, epoch_windows=200)
    narrow = str(tmp_path / "narrow.pt")
    train.train([clips_dir], narrow, hidden=64, ffn=1, **kw)
    model, ckpt = checkpoint.load(narrow)
    assert ckpt["config"]["hidden"] == 64 and ckpt["config"]["ffn"] == 1
    assert model.net.head.fc1.out_features == 64 and model.net.root_head.fc1.out_features == 64
    assert model.net.blocks[0].ffn.up.out_features == 90   # 1 x the 6 x 15 features
    # A wider pose head keeping the narrow run's branch: the branch keeps its 64.
    wide = str(tmp_path / "wide.pt")
    train.train([clips_dir], wide, hidden=128, root_from=narrow, **kw)
    model, ckpt = checkpoint.load(wide)
    assert ckpt["config"]["hidden"] == 128 and ckpt["config"]["root_hidden"] == 64
    assert model.net.head.fc1.out_features == 128 and model.net.root_head.fc1.out_features == 64


def test_eval_counts_a_pop_where_a_joint_turns_too_far_in_one_frame():
    from dualpose.model.base.rotations import matrix_from_axis_angle
    from dualpose.model.training import evaluate
    deg = torch.tensor([0.0, 10.0, 100.0, 100.0, 5.0])      # joint 1's turn about z, frame by frame
    aa = torch.zeros(5, 2, 3)
    aa[:, 1, 2] = torch.deg2rad(deg)
    shown = matrix_from_axis_angle(aa)
    clip = torch.tensor([0, 0, 0, 0, 1])                      # frame 4 starts another clip
    first, last = evaluate.turns(shown[:2], clip[:2])        # two batches, carried across
    second, _ = evaluate.turns(shown[2:], clip[2:], last)
    assert torch.allclose(torch.cat((first, second)), torch.tensor([0.0, 10.0, 90.0, 0.0, 0.0]), atol=1e-3)
    assert (torch.cat((first, second)) > evaluate.POP_DEG).sum() == 1


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
def test_eval_reports_each_motion_kind_and_their_macro_mean(clips_dir):
    from dualpose.addon.core import paths
    from dualpose.model.training import evaluate
    model, _ = checkpoint.load(paths.bundled("dualpose.pt"))
    clips = [dataset.load_clip(f) for f in data.clip_files([clips_dir])]
    r = evaluate.evaluate(model, clips, runs=1)
    kinds = {data.kind_of(c["source"]) for c in clips if c["imu"].shape[0] >= data.WINDOW + data.FUTURE}
    assert set(r["kinds"]) == kinds and len(kinds) >= 2
    assert sum(g["windows"] for g in r["kinds"].values()) == r["windows"]
    # the macro figure weighs each kind once, whatever its windows
    for key in ("reconstruction_mm", "prediction_mm", "jitter", "pops_per_min"):
        assert r["macro"][key] == pytest.approx(sum(g[key] for g in r["kinds"].values()) / len(kinds))
    assert all("translation_mm" in g and "foot_skate_mm_s" in g for g in r["kinds"].values())

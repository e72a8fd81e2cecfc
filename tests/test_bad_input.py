"""Bad files, bad values, bad paths, a full disk and huge values, as a hostile user gives them
(issue 13). Each CLI case checks the exit code (2 usage, 1 runtime), one stderr line naming the
problem, no traceback, existing files unchanged and no non-finite value in any output."""
import json
import math
import os
import pathlib
import subprocess
import sys

import pytest
import torch
from cli_helpers import cli, digest, failed
from dualpose.addon.core import frames, protocols
from dualpose.addon.core.devices import hub
from dualpose.model.base import dataset, files, skeleton
from dualpose.model.base.errors import DualPoseError
from dualpose.model.network import checkpoint, networks
from dualpose.model.network.posemodel import PoseModel

CMU = "cmu_cgspeed_mb/02_01.bvh"


pytestmark = pytest.mark.usefixtures("registered")


def _model(tmp_path, name="m.pt", fill=None, **config):
    torch.manual_seed(0)
    model = PoseModel(networks.model_config(arch="dual", layers=1, **config), skeleton.layout(6))
    networks.forget_folds(model)
    if fill is not None:
        with torch.no_grad():
            for p in model.net.parameters():
                p.fill_(fill)
    return checkpoint.save(tmp_path / name, model)


def _bvh(mocap, tmp_path, edit, name="bad.bvh"):
    """A copy of CMU 02_01 with its text edited."""
    text = (mocap / CMU).read_text()
    out = tmp_path / name
    out.write_text(edit(text))
    return out


def _set_value(text, frame, column, value):
    head, motion = text.split("MOTION", 1)
    lines = motion.split("\n")
    data = [i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("Frame")]
    parts = lines[data[frame]].split()
    parts[column] = value
    lines[data[frame]] = " ".join(parts)
    return head + "MOTION" + "\n".join(lines)


# --- usage: exit 2 while the arguments parse, before the model loads -------------------------

@pytest.mark.parametrize("argv, words", [
    (("bake", "--bvh", "x.bvh", "--frames", "0", "--out", "o.blend"), ["--frames", "range"]),
    (("replay", "--take", "x.take", "--rate", "0"), ["--rate", "range"]),
    (("train", "--data", "d", "--out", "o.pt", "--epochs", "0"), ["--epochs", "range"]),
    (("train", "--data", "d", "--out", "o.pt", "--rot-weight", "nan"), ["--rot-weight", "finite"]),
    (("train", "--data", "d", "--out", "o.pt", "--lr", "0"), ["--lr", "range"]),
    (("live", "--port", "/dev/null", "--seconds", "-1"), ["--seconds"]),
    (("eval", "--bvh", "x.bvh", "--runs", "0"), ["--runs"]),
])
def test_option_mistakes_exit_2(capsys, argv, words):
    failed(capsys, 2, words, *argv)


# --- bad BVH files ---------------------------------------------------------------------------

def test_truncated_bvh_is_one_line(capsys, mocap, tmp_path):
    """Found: Blender's importer traceback leaked and the last line named no problem."""
    bvh = _bvh(mocap, tmp_path, lambda t: t[:len(t) * 2 // 3])
    failed(capsys, 1, ["truncated"], "synth", "--bvh", bvh, "--out", tmp_path / "clips")
    assert not (tmp_path / "clips").exists() or not list((tmp_path / "clips").iterdir())


@pytest.mark.parametrize("value", ["nan", "inf", "1e300"])
def test_non_finite_bvh_rotation_is_refused_with_joint_and_frame(capsys, mocap, tmp_path, value):
    """Found: NaN/inf/1e300 in a joint's rotation channel gave a 305 m/s^2 spike; only root NaN was caught.
    Column 40 is a rotation channel of LeftFoot (6 root channels, then 3 per joint)."""
    bvh = _bvh(mocap, tmp_path, lambda t: _set_value(t, 120, 40, value))
    line = failed(capsys, 1, ["frame 120", "joint"], "synth", "--bvh", bvh, "--out", tmp_path / "clips")
    assert "rotation" in line


def test_bvh_importer_rejects_what_check_refuses(mocap, tmp_path):
    from dualpose.addon.blender import mocap as mocap_io
    bvh = _bvh(mocap, tmp_path, lambda t: _set_value(t, 3, 7, "abc"))
    with pytest.raises(DualPoseError, match="not a number"):
        mocap_io.check_bvh(bvh)


# --- bad checkpoints -------------------------------------------------------------------------

def test_nan_checkpoint_refused_by_bake_eval_and_demo(capsys, mocap, tmp_path):
    """Found: a NaN checkpoint baked 30 rest-pose keys; eval and demo reported NaN with exit 0."""
    bad = _model(tmp_path, "nan.pt", fill=float("nan"))
    out = tmp_path / "out.blend"   # the user's .blend: a bake may replace it, a failed one never does
    import bpy
    bpy.ops.wm.save_as_mainfile(filepath=str(out), copy=True)
    before = digest(out)
    failed(capsys, 1, ["non-finite", "nan.pt"], "bake", "--bvh", mocap / CMU, "--frame", 200, "--model", bad,
           "--out", out)
    assert digest(out) == before
    failed(capsys, 1, ["non-finite"], "eval", "--model", bad, "--bvh", mocap / CMU)
    failed(capsys, 1, ["non-finite"], "demo", "--model", bad, "--out", tmp_path / "demo")


def test_huge_config_is_bounded_before_allocating(tmp_path):
    """Found: a checkpoint config with a huge `hidden` allocated gigabytes before it failed."""
    path = _model(tmp_path)
    ckpt = torch.load(path, weights_only=True)
    ckpt["config"]["hidden"] = 10 ** 9
    torch.save(ckpt, path)
    with pytest.raises(DualPoseError, match="hidden=1000000000 is outside"):
        checkpoint.load(path)


@pytest.mark.parametrize("drop", ["state_dict", "sites", "config"])
def test_malformed_checkpoint_names_file_and_fix(tmp_path, drop):
    """Found: bare KeyError messages ('state_dict') that named neither the file nor the fix."""
    path = _model(tmp_path)
    ckpt = torch.load(path, weights_only=True)
    del ckpt[drop]
    torch.save(ckpt, path)
    with pytest.raises(DualPoseError, match=f"m.pt .*no {drop}.*train it again"):
        checkpoint.read(path)


# --- bad takes -------------------------------------------------------------------------------

def test_bad_take_never_advises_weights_only_false(capsys, tmp_path):
    """Found: PyTorch's six-line message advising weights_only=False."""

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))
    take = tmp_path / "evil.take"
    import pickle
    take.write_bytes(pickle.dumps({"x": Evil()}))
    line = failed(capsys, 1, ["not a DualPose take"], "replay", "--take", take, "--seconds", 1)
    assert "weights_only" not in line
    plain = tmp_path / "dict.take"
    torch.save({"format_version": 1}, plain)
    failed(capsys, 1, ["take"], "replay", "--take", plain, "--seconds", 1)


def test_replay_reads_the_recovery_journal(tmp_path):
    """Found: after a crash, replay could not read the take's journal; bake could."""
    from dualpose.addon.cli import replay
    from dualpose.addon.core import take as takefile
    from dualpose.addon.core.protocols import RawSample
    path = tmp_path / "crashed.take"
    sites = list(skeleton.layout(6))
    writer = takefile.TakeWriter(path, sites, protocol="hub-bin")
    for k in range(5):
        for s in range(6):
            writer.raw(s, 0.01 * k, RawSample((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), k, k))
    writer.flush()
    writer._queue.put(None)   # the writer thread drains the journal, then the session "crashes"
    writer._thread.join()
    assert takefile.journal_path(path).is_file() and not path.exists()   # as a crash leaves it
    got_sites, frames_ = replay.take_frames(path)
    assert list(got_sites) == sites and len(frames_) == 5
    writer._file.close()


# --- bad paths -------------------------------------------------------------------------------

def test_live_record_path_checked_before_the_performance(capsys, tmp_path):
    """Found: --record into a missing folder ran to the end, failed at the save and deleted the take."""
    line = failed(capsys, 1, ["does not exist"], "live", "--port", "loop://", "--protocol", "hub-bin",
                  "--seconds", 30, "--record", tmp_path / "missing" / "out.blend")
    assert "missing" in line


def test_bake_out_checked_before_the_model_loads(capsys, mocap, tmp_path):
    failed(capsys, 1, ["does not exist"], "bake", "--bvh", mocap / CMU, "--frame", 200,
           "--model", tmp_path / "no-such-model.pt", "--out", tmp_path / "missing" / "o.blend")


def test_replay_link_refuses_existing_paths(capsys, tmp_path):
    """Found: `replay --link P` replaced a user's P0 with a symlink and deleted it on exit."""
    prefix = tmp_path / "imu"
    user = tmp_path / "imu0"
    user.write_text("my notes")
    from dualpose.addon.cli.replay import Links
    with pytest.raises(DualPoseError, match="already exists"):
        Links(str(prefix), 1)
    assert user.read_text() == "my notes" and not user.is_symlink()


def test_synth_names_never_collide(capsys, mocap, tmp_path):
    """Found: `a b.bvh` and `a_b.bvh` were written to one file, the first overwritten, two clips reported."""
    src = (mocap / CMU).read_text()
    a, b = tmp_path / "a b.bvh", tmp_path / "a_b.bvh"
    a.write_text(src)
    b.write_text(src)
    rc, out, err = cli(capsys, "synth", "--bvh", a, b, "--out", tmp_path / "clips", "--json")
    assert rc == 0, err[-1000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["clips"] == 2 and len(set(summary["files"])) == 2
    assert sorted(p.name for p in (tmp_path / "clips").iterdir()) == sorted(pathlib.Path(f).name
                                                                          for f in summary["files"])
    for f in summary["files"]:   # no non-finite value in any output
        clip = dataset.load_clip(f)
        assert all(bool(torch.isfinite(v).all()) for v in clip.values() if isinstance(v, torch.Tensor))


# --- a full disk -----------------------------------------------------------------------------

@pytest.fixture
def full_disk(tmp_path):
    """A 256 KiB tmpfs (root), else None."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                        capture_output=True).returncode == 0 if os.geteuid() == 0 else False
    yield mnt if ok else None
    if ok:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_full_disk_keeps_the_old_file_and_names_the_disk(full_disk, tmp_path):
    """Found: a full disk left half-written .pt files and said `Error: Success` or torch's message."""
    if full_disk is None:
        pytest.skip("no tmpfs (not root); test_file_size_limit covers the same path")
    big = PoseModel(networks.model_config(arch="dual", layers=3), skeleton.layout(6))
    old = full_disk / "model.pt"
    old.write_bytes(b"previous checkpoint")
    with pytest.raises(DualPoseError, match=r"disk is full.*small"):
        checkpoint.save(old, big)
    assert old.read_bytes() == b"previous checkpoint"
    assert [p.name for p in full_disk.iterdir()] == ["model.pt"]   # no partial temporary left
    clip = {k: torch.zeros(200, 6, 15) if k == "imu" else None for k in dataset.KEYS}
    clip["source"] = {"file": "x.bvh"}
    clip["imu"] = torch.zeros(20000, 6, 15)
    with pytest.raises(DualPoseError, match="disk is full"):
        dataset.save_clip(clip, full_disk)
    assert [p.name for p in full_disk.iterdir()] == ["model.pt"]


@pytest.mark.slow   # subprocesses and signals, 6-17 s: the fast tier stays under 3 minutes
def test_file_size_limit_is_a_clear_error(tmp_path):
    """The same path without root: RLIMIT_FSIZE in a child process (EFBIG)."""
    code = f"""
import resource, signal, torch
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536))
from dualpose.model.base import files
from dualpose.model.base.errors import DualPoseError
try:
    files.save_torch({{"w": torch.zeros(1_000_000)}}, {str(tmp_path / "big.pt")!r})
except DualPoseError as exc:
    print("ERROR", exc)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "ERROR cannot write" in proc.stdout and "limit" in proc.stdout, proc.stdout + proc.stderr
    assert not list(tmp_path.iterdir())


# --- huge values, NaN poses ------------------------------------------------------------------

def _hub(quat=(1.0, 0.0, 0.0, 0.0), acc=(0.0, 0.0, 9.8), gyro=(0.0, 0.0, 0.0)):
    return hub.HubSample(1, 0, 0, quat, acc, gyro)


@pytest.mark.parametrize("form", ["csv", "binary"])
def test_huge_hub_values_are_rejected_and_counted(form):
    """Found: 1e39 as text and 3e38 in binary passed the NaN check and filled the take with NaN poses."""
    proto = protocols.get("hub-csv" if form == "csv" else "hub-bin")
    if form == "csv":
        line = ",".join(["1", "0", "0", "1.0", "0", "0", "0", "1e39", "0", "9.8", "0", "0", "0"])
        data = f"{line}*{hub._xor(line):02X}\n".encode()
    else:
        data = hub.encode_binary(_hub(acc=(3e38, 0.0, 9.8)))
    samples = proto.parser().feed(data)
    raws = [proto.convert(s)[1] for s in samples]
    assert raws and not any(frames.finite_sample(r) for r in raws)
    good = proto.convert(proto.parser().feed(hub.encode_binary(_hub()) if form == "binary" else
                                              hub.encode_csv(_hub()))[0])[1]
    assert frames.finite_sample(good)


@pytest.mark.parametrize("field, value", [("quat", (3.0, 0.0, 0.0, 0.0)), ("quat", (0.0, 0.0, 0.0, 0.0)),
                                          ("acc", (0.0, 0.0, 1e5)), ("gyro", (0.0, 500.0, 0.0)),
                                          ("acc", (0.0, math.nan, 9.8))])
def test_sample_ranges_per_quantity(field, value):
    raw = protocols.RawSample((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 9.8), (0.0, 0.0, 0.0))
    assert frames.finite_sample(raw)
    setattr(raw, field, value)
    assert not frames.finite_sample(raw)


def test_no_key_from_a_non_finite_pose(scene, mocap):
    from dualpose.addon.blender import animdata, keying
    from dualpose.addon.blender import mocap as mocap_io
    obj, _ = mocap_io.import_bvh(mocap / CMU)
    action = obj.animation_data.action
    before = {(fc.data_path, fc.array_index): len(fc.keyframe_points) for fc in animdata.fcurves(obj, action)}
    local = torch.eye(3, dtype=torch.float64).expand(3, 22, 3, 3).clone()
    local[1, 5] = float("nan")
    with pytest.raises(DualPoseError, match="not finite"):
        keying.key_pose(obj, action, keying.Applier(obj), local, [300.0, 301.0, 302.0])
    assert before == {(fc.data_path, fc.array_index): len(fc.keyframe_points) for fc in animdata.fcurves(obj, action)}


@pytest.fixture(scope="module")
def two_subjects(tmp_path_factory, mocap):
    """Clips of CMU subjects 2 and 9 (61 frames: padded), and an 18-frame clip (subject 1) that training skips."""
    from dualpose.addon.blender import sources
    tmp = tmp_path_factory.mktemp("subjects")
    clips = tmp / "clips"
    for rel in (CMU, "cmu_daz_przestr/09_03.bvh"):
        dataset.save_clip(sources.clip_from_bvh(mocap / rel), clips)
    text = (mocap / CMU).read_text()
    head, motion = text.split("MOTION", 1)
    lines = motion.strip().split("\n")
    (tmp / "aaa").mkdir()
    short = tmp / "aaa" / "01_01.bvh"   # sorts first: the old bug shifted every id after it
    short.write_text(head + "MOTION\nFrames: 40\n" + "\n".join(lines[1:42]) + "\n")
    dataset.save_clip(sources.clip_from_bvh(short), clips)
    return clips


@pytest.mark.slow   # subprocesses and signals, 6-17 s: the fast tier stays under 3 minutes
def test_training_stops_on_a_non_finite_loss(tmp_path, two_subjects):
    """Found: `train --rot-weight nan` saved a checkpoint that was mostly NaN."""
    from dualpose.model.training import train
    out = tmp_path / "nan.pt"
    with pytest.raises(DualPoseError, match="diverged"):
        train.train([str(two_subjects)], str(out), layers=1, epochs=1, batch=8, epoch_windows=64,
                    rot_weight=math.nan, mirrored=False, noise=False, val_subjects=["cmu2"])
    assert not out.exists() and not pathlib.Path(str(out) + ".last").exists()


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
def test_checkpoint_records_the_split_it_used(tmp_path, two_subjects):
    """Found: clips_val named skipped clips and omitted used ones (filtered ids, unfiltered list)."""
    from dualpose.model.training import train
    out = tmp_path / "m.pt"
    train.train([str(two_subjects)], str(out), layers=1, epochs=1, batch=8, epoch_windows=64,
                mirrored=False, noise=False, val_subjects=["cmu2"], lr=3e-4)
    meta = checkpoint.read(out)["meta"]
    assert meta["lr"] == 3e-4   # the recipe's learning rate is recorded
    assert [pathlib.Path(p).name for p in meta["clips_val"]] == ["cmu_cgspeed_mb__02_01.pt"]
    assert [pathlib.Path(p).name for p in meta["clips_train"]] == ["cmu_daz_przestr__09_03.pt"]


def test_strict_json():
    """Found: --json could print NaN or Infinity, which strict JSON parsers reject."""
    from dualpose.addon.cli.common import strict_json
    text = json.dumps(strict_json({"a": math.nan, "b": [math.inf, 1.5], "c": {"d": -math.inf}}), allow_nan=False)
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": {"d": None}}


def test_binary_float_struct_sanity():
    # 3e38 is finite in float32 and survives the wire: the range check, not isfinite, must catch
    # it. Where it falls: 64 g = 64 x 9.80665 = 627.6256 m/s^2 of specific force, through hub-bin.
    proto = protocols.get("hub-bin")

    def through_the_wire(acc):
        (sample,) = proto.parser().feed(hub.encode_binary(_hub(acc=acc)))
        return proto.convert(sample)[1]
    for az, kept in ((3e38, False), (628.0, False), (627.0, True), (9.8, True)):
        raw = through_the_wire((0.0, 0.0, az))
        assert math.isfinite(raw.acc[2]) and abs(raw.acc[2] - az) <= 1e-6 * az   # the wire kept it
        assert frames.finite_sample(raw) is kept, az
    assert files.disk_error("x.pt", OSError(28, "No space left on device")).args[0].startswith("cannot write x.pt")


def test_absent_joints_are_where_the_canonical_skeleton_puts_them(scene, mocap):
    """Found: for a joint the rig lacks, `joints` stored the pelvis position (both feet of Daz-friendly)."""
    from dualpose.addon.blender import mocap as mocap_io
    from dualpose.addon.blender import sensors, synth
    from dualpose.addon.blender.binding import Binding
    from dualpose.model.base import fk
    obj, fps = mocap_io.import_bvh(mocap / "cmu_daz_przestr/09_03.bvh")
    sensors.place(obj, 6)
    absent = [j for j, ok in enumerate(Binding(obj).mapped) if not ok]
    assert absent   # Daz-friendly has no toe joints
    clip = synth.synthesize(obj, fps=fps)
    joints = clip["joints"].double()
    glob = fk.canonical_fk(clip["rotations"].double())[1]
    offsets = fk.canonical_offsets(torch.float64)
    for j in absent:
        par = skeleton.PARENTS[j]
        assert (joints[:, j] - joints[:, 0]).norm(dim=-1).min() > 0.05, skeleton.JOINTS[j]   # not the pelvis
        want = joints[:, par] + (glob[:, par] @ offsets[j].unsqueeze(-1)).squeeze(-1)
        assert torch.allclose(joints[:, j], want, atol=1e-4), skeleton.JOINTS[j]


def test_live_failure_at_the_end_keeps_the_take(capsys, tmp_path):
    """Found: a failed save at the end deleted the temporary take: the performance was gone."""
    line = failed(capsys, 1, ["the take is kept at"], "live", "--port", "loop://", "--protocol", "hub-bin",
                  "--seconds", 0.5, "--calibrate", "none", "--direct", "--record", tmp_path / "out.blend")
    kept = pathlib.Path(line.split("the take is kept at ")[1].split(" ")[0])
    try:
        assert kept.exists()
        assert not (tmp_path / "out.blend").exists()
    finally:
        for p in kept.parent.glob(kept.name + "*"):
            p.unlink()


def test_eval_root_plot_draws_both_paths_and_checks_its_path_first(capsys, mocap, tmp_path):
    model = _model(tmp_path, root="imu")
    failed(capsys, 1, ["does not exist"], "eval", "--model", model, "--bvh", mocap / CMU, "--runs", "1",
           "--root-plot", tmp_path / "no" / "p.svg")
    out = tmp_path / "p.svg"
    rc, _, err = cli(capsys, "eval", "--model", model, "--bvh", mocap / CMU, "--runs", "1", "--root-plot", out)
    assert rc == 0, err[-1500:]
    svg = out.read_text()
    assert svg.count("<polyline") == 2 and "truth" in svg and "DualPose (heads)" in svg

"""Edges a user meets (issue 23): outputs that are inputs, files replaced, messages that name
the cause. Each case runs the real CLI on real files in headless Blender."""
import pathlib
import shutil

import bpy
import pytest
from cli_helpers import cli, digest, failed
from mocap_edits import still_bvh

CMU = "cmu_cgspeed_mb/02_01.bvh"
ROOT = pathlib.Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "addon" / "data"


pytestmark = pytest.mark.usefixtures("registered")


# --- item 3: no output path is an input ----------------------------------------------------------

def test_eval_json_onto_an_input_clip_is_refused(capsys, tmp_path):
    """Found: `eval --data D --json D/clip.pt` replaced the clip with the report, exit 0."""
    data = tmp_path / "clips"
    data.mkdir()
    clip = data / "clip.pt"
    shutil.copy(BUNDLED / "demo_take.pt", clip)
    before = digest(clip)
    failed(capsys, 2, ["--json", "would replace the input --data"], "eval", "--data", data, "--json", clip)
    assert digest(clip) == before


@pytest.mark.parametrize("case", ["same", "link", "folder"])
def test_outputs_naming_inputs_are_refused(capsys, mocap, tmp_path, case):
    bvh = tmp_path / "walk.bvh"
    shutil.copy(mocap / CMU, bvh)
    before = digest(bvh)
    if case == "same":
        argv = ("bake", "--bvh", bvh, "--frame", 200, "--out", bvh)
    elif case == "link":   # the same file through a symlink
        (tmp_path / "out.blend").symlink_to(bvh)
        argv = ("bake", "--bvh", bvh, "--frame", 200, "--out", tmp_path / "out.blend")
    else:   # table's checkpoints and results into its own data folder
        argv = ("table", "--data", tmp_path, "--out", tmp_path, "--quick")
    failed(capsys, 2, ["would replace the input"], *argv)
    assert digest(bvh) == before


def test_bake_onto_its_own_blend_keeps_the_previous_as_blend1(capsys, mocap, tmp_path):
    out = tmp_path / "take.blend"
    rc, _, err = cli(capsys, "bake", "--bvh", mocap / CMU, "--frame", 200, "--out", out)
    assert rc == 0, err[-1500:]
    first = digest(out)
    arm = next(o.name for o in bpy.data.objects if o.type == "ARMATURE")
    rc, _, err = cli(capsys, "bake", "--blend", out, "--armature", arm, "--frame", 200, "--out", out)
    assert rc == 0, err[-1500:]
    assert digest(out.with_name("take.blend1")) == first and digest(out) != first


@pytest.mark.parametrize("flag", ["--take", "--record"])
def test_live_refuses_to_replace_a_take_or_blend_without_force(capsys, tmp_path, flag):
    existing = tmp_path / ("old.take" if flag == "--take" else "old.blend")
    existing.write_bytes(b"a take from yesterday")
    argv = ("live", "--port", "loop://", "--protocol", "hub-bin", "--seconds", 0.3, "--calibrate", "none",
            "--direct", flag, existing)
    failed(capsys, 2, [flag, "already exists", "--force"], *argv)
    assert existing.read_bytes() == b"a take from yesterday"
    if flag == "--take":   # a crashed run's journal is a take too
        existing.unlink()
        journal = tmp_path / "old.take.jsonl"
        journal.write_text("{}\n")
        failed(capsys, 2, ["old.take.jsonl already exists"], *argv)
        journal.unlink()
        existing.write_bytes(b"a take from yesterday")
    if flag == "--take":
        rc, _, err = cli(capsys, *argv, "--force")
        assert rc == 0, err[-1500:]
        assert existing.read_bytes() != b"a take from yesterday"
    else:   # --force passes the check; no poses came over loop://, so nothing is saved
        line = failed(capsys, 1, ["no shown poses"], *argv, "--force")
        kept = pathlib.Path(line.split("the take is kept at ")[1].split(" ")[0])
        for p in kept.parent.glob(kept.name + "*"):
            p.unlink()


# --- item 6: one line that names the real cause ----------------------------------------------------

def _without_joints(text, drop):
    """A BVH with the joints named in ``drop`` (and everything below them) cut out, their MOTION
    columns too."""
    head, motion = text.split("MOTION", 1)
    kept, keep_cols, depth, skip_at = [], [], 0, None
    for line in head.split("\n"):
        word = line.split()[0] if line.split() else ""
        if skip_at is None and word == "JOINT" and line.split()[1] in drop:
            skip_at = depth
        if word == "CHANNELS":
            keep_cols += [skip_at is None] * int(line.split()[1])
        if word == "{":
            depth += 1
        elif word == "}":
            depth -= 1
            if skip_at is not None and depth == skip_at:
                skip_at = None
                continue
        if skip_at is None:
            kept.append(line)
    lines = motion.split("\n")
    body = [" ".join(v for v, k in zip(ln.split(), keep_cols, strict=True) if k)
            if ln.strip() and ":" not in ln else ln
            for ln in lines]
    return "\n".join(kept) + "MOTION" + "\n".join(body)


def _edited(mocap, tmp_path, name, edit, encoding="utf-8"):
    out = tmp_path / name
    out.write_text(edit((mocap / CMU).read_text()), encoding=encoding)
    return out


@pytest.mark.parametrize("case, words", [
    ("bom", ["byte-order mark", "without a BOM"]),
    ("trailing", ["text after its 343 frames", "'junk here'"]),
    ("frame_time_0", ["Frame Time is 0", "positive"]),
    ("frame_time_negative", ["Frame Time is -0.01", "positive"]),
    ("no_legs", ["no left leg, no right leg"]),
    ("folder", ["is a folder", "*.bvh"]),
])
def test_bad_bvh_names_its_cause(capsys, mocap, tmp_path, case, words):
    import re
    edits = {
        "bom": lambda t: t,
        "trailing": lambda t: t.rstrip("\n") + "\njunk here\n",
        "frame_time_0": lambda t: re.sub(r"Frame Time:\s*\S+", "Frame Time: 0", t),
        "frame_time_negative": lambda t: re.sub(r"Frame Time:\s*\S+", "Frame Time: -0.01", t),
        "no_legs": lambda t: _without_joints(t, {"LHipJoint", "RHipJoint"}),
    }
    if case == "folder":
        bvh = tmp_path / "walks.bvh"
        bvh.mkdir()
    else:
        bvh = _edited(mocap, tmp_path, f"{case}.bvh", edits[case], "utf-8-sig" if case == "bom" else "utf-8")
    line = failed(capsys, 1, words, "synth", "--bvh", bvh, "--out", tmp_path / "clips")
    assert "ops.py" not in line and "explicit mapping" not in line and "above the hips" not in line
    assert not (tmp_path / "clips").exists() or not list((tmp_path / "clips").iterdir())


def test_a_bad_later_file_fails_before_any_clip_is_written(capsys, mocap, tmp_path):
    bad = _edited(mocap, tmp_path, "bad.bvh", lambda t: t + "junk\n")
    failed(capsys, 1, ["bad.bvh", "text after"], "synth", "--bvh", mocap / CMU, bad, "--out", tmp_path / "clips")
    assert not (tmp_path / "clips").exists() or not list((tmp_path / "clips").iterdir())


def test_checkpoint_in_a_data_folder_and_as_a_take(capsys, tmp_path):
    data = tmp_path / "clips"
    data.mkdir()
    shutil.copy(BUNDLED / "dualpose.pt", data / "model.pt")
    failed(capsys, 1, ["is a model checkpoint, not a dataset clip", "--model"], "eval", "--data", data,
           "--runs", 1)
    failed(capsys, 1, ["is a model checkpoint, not a take", "--model"], "replay", "--take",
           data / "model.pt", "--seconds", 1)


def test_a_250_character_name_is_a_valid_output(capsys, mocap, tmp_path):
    """Found: the temporary file beside the output took the name past 255 bytes."""
    bvh = tmp_path / ("w" * 246 + ".bvh")
    shutil.copy(mocap / CMU, bvh)
    rc, _, err = cli(capsys, "synth", "--bvh", bvh, "--out", tmp_path / "clips")
    assert rc == 0, err[-1500:]
    assert [p.name for p in (tmp_path / "clips").iterdir()] == ["w" * 246 + ".pt"]


def test_synth_plot_folder_checked_before_the_clip(capsys, mocap, tmp_path):
    failed(capsys, 1, ["does not exist"], "synth", "--bvh", mocap / CMU, "--out", tmp_path / "clips",
           "--plot", tmp_path / "missing" / "streams.svg")
    assert not (tmp_path / "clips").exists()


# --- item 12: names keep their letters -------------------------------------------------------------

def test_clip_names_keep_unicode_letters(capsys, mocap, tmp_path):
    """Found: "走る" became `u___`."""
    folder = tmp_path / "データ"
    folder.mkdir()
    bvh = folder / "走る walk.bvh"
    shutil.copy(mocap / CMU, bvh)
    rc, _, err = cli(capsys, "synth", "--bvh", bvh, "--out", tmp_path / "clips")
    assert rc == 0, err[-1500:]
    assert [p.name for p in (tmp_path / "clips").iterdir()] == ["データ__走る_walk.pt"]


# --- item 9: Blender's chatter off stdout, shown with --verbose ---------------------------------------

@pytest.mark.slow   # subprocesses and signals, 6-17 s: the fast tier stays under 3 minutes
def test_blender_chatter_is_caught_and_shown_with_verbose(mocap, tmp_path):
    """Found: eval --bvh on 27 clips printed hundreds of importer lines before its table. The real
    program in a subprocess: the BVH importer's Python prints and Blender's C-level save message."""
    import json
    import subprocess
    import sys
    dualpose = pathlib.Path(sys.executable).parent / "dualpose"
    argv = [str(dualpose), "bake", "--bvh", str(mocap / CMU), "--frame", "150", "--out", str(tmp_path / "o.blend")]
    quiet = subprocess.run(argv + ["--json"], capture_output=True, text=True, timeout=300)
    assert quiet.returncode == 0, quiet.stderr[-2000:]
    assert len(quiet.stdout.splitlines()) == 1 and json.loads(quiet.stdout)["frames_baked"] == 30, quiet.stdout
    assert "parsing bvh" not in quiet.stdout + quiet.stderr and "Saved" not in quiet.stdout + quiet.stderr
    loud = subprocess.run(argv + ["--verbose"], capture_output=True, text=True, timeout=300)
    assert loud.returncode == 0, loud.stderr[-2000:]
    assert loud.stdout.startswith("baked 30 frames") and len(loud.stdout.splitlines()) == 1, loud.stdout
    assert "parsing bvh" in loud.stderr and "Saved" in loud.stderr
    failing = subprocess.run(argv[:-2] + ["--out", str(tmp_path / "missing" / "o.blend")], capture_output=True,
                             text=True, timeout=300)   # errors still come through
    assert failing.returncode == 1 and "does not exist" in failing.stderr and not failing.stdout


# --- item 11: a bake reads the source action; one armature needs no name -----------------------------

def test_a_second_bake_reads_the_source_action_and_needs_no_armature_name(capsys, mocap, tmp_path):
    """Found: the first bake left '02_01 predicted' active, so a second one baked '02_01 predicted
    predicted'; and --blend without --armature said "no armature 'None'"."""
    import json
    first, second = tmp_path / "first.blend", tmp_path / "second.blend"
    rc, _, err = cli(capsys, "bake", "--bvh", mocap / CMU, "--frame", 200, "--out", first)
    assert rc == 0, err[-1500:]
    rc, out, err = cli(capsys, "bake", "--blend", first, "--frame", 150, "--out", second, "--json")
    assert rc == 0, err[-1500:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["source_action"] == "02_01" and not summary["action"].endswith("predicted predicted"), summary
    rc, out, err = cli(capsys, "bake", "--blend", first, "--range", "--out", tmp_path / "range.blend")
    assert rc == 0, err[-1500:]
    assert "from '02_01' into" in out, out
    bpy.data.objects.new("another", bpy.data.armatures.new("another"))
    bpy.context.scene.collection.objects.link(bpy.data.objects["another"])
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "two.blend"))
    failed(capsys, 1, ["holds 2 armatures", "another", "--armature"], "bake", "--blend", tmp_path / "two.blend",
           "--frame", 150, "--out", tmp_path / "o.blend")


# --- items 4, 5, 13: a take kept whatever ends the run; journals read directly; links removed ------

def _live_argv(take, *more):
    return ("live", "--port", "loop://", "--protocol", "hub-bin", "--calibrate", "none", "--direct",
            "--take", take, *more)


def _block_once_recording(take):
    """A thread that puts a folder where the take goes as soon as its journal exists (the run is
    recording): the final rename then fails."""
    import threading
    import time

    def block():
        end = time.monotonic() + 60
        while not pathlib.Path(f"{take}.jsonl").exists() and time.monotonic() < end:
            time.sleep(0.02)
        take.mkdir()
    t = threading.Thread(target=block, daemon=True)
    t.start()
    return t


@pytest.mark.slow   # a live run and a thread racing it for the take's place: decided by the clock
def test_a_take_that_cannot_be_saved_names_its_journal(capsys, tmp_path):
    """Found: with the folder made unwritable during the run, live said "nothing was written" while
    the take's journal (1 MB) was there. The take's place becomes a folder mid-run (root ignores
    read-only folders; a folder in the way fails for everyone)."""
    take = tmp_path / "t.take"
    _block_once_recording(take)
    line = failed(capsys, 1, ["could not be saved", "all of it is in its journal", "t.take.jsonl",
                              "bake --range --take"], *_live_argv(take, "--seconds", 2))
    assert "nothing was written" not in line and (tmp_path / "t.take.jsonl").is_file()
    take.rmdir()
    (tmp_path / "t.take.jsonl").unlink()
    _block_once_recording(take)   # with --record: the message names the journal too
    failed(capsys, 1, ["the take is kept at", "t.take.jsonl"],
           *_live_argv(take, "--seconds", 2, "--record", tmp_path / "r.blend"))


@pytest.mark.slow   # subprocesses and signals, 6-17 s: the fast tier stays under 3 minutes
def test_sigterm_stops_a_recording_like_ctrl_c(tmp_path):
    """Found: SIGTERM exited 143 with no message, and only the take's journal remained."""
    import signal
    import subprocess
    import sys
    import time
    dualpose = pathlib.Path(sys.executable).parent / "dualpose"
    take = tmp_path / "t.take"
    proc = subprocess.Popen([str(dualpose), *map(str, _live_argv(take))], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while not (tmp_path / "t.take.jsonl").exists() and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.1)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert take.is_file() and not (tmp_path / "t.take.jsonl").exists()
    from dualpose.addon.core import take as takefile
    assert takefile.load(take)["sites"]


def _journal_only(path):
    """A take's journal as a crashed session leaves it: the demo take's IMU, written by the real
    TakeWriter, never closed."""
    import torch
    from dualpose.addon.core import take as takefile
    from dualpose.addon.core.protocols import RawSample
    from dualpose.model.base.rotations import matrix_to_quat
    clip = torch.load(BUNDLED / "demo_take.pt", weights_only=True)
    imu = clip["imu"].float()
    w = takefile.TakeWriter(path, clip["sites"], "hub-bin", flush_every=0.0)
    for k in range(imu.shape[0]):
        for s in range(imu.shape[1]):
            q = tuple(matrix_to_quat(imu[k, s, :9].reshape(3, 3).double()).tolist())
            w.raw(s, k / 60, RawSample(q, tuple(imu[k, s, 9:12].tolist()), tuple(imu[k, s, 12:15].tolist()), seq=k))
        w.frame(k, k / 60, imu[k], [True] * imu.shape[1], None)
    w.maybe_flush(0.0)
    w.maybe_flush(1.0)
    w._queue.put(None)   # the writer thread writes what it was handed and stops: no close()
    w._thread.join()
    w._file.close()
    return takefile.journal_path(path)


def test_bake_and_replay_read_a_journal_given_directly(capsys, mocap, tmp_path):
    """Found: `bake --take T.take.jsonl` and `replay --take T.take.jsonl` said "not a DualPose take".
    Both read the whole journal: every frame of the take it holds, its sensors."""
    import json

    import torch
    journal = _journal_only(tmp_path / "t.take")
    assert journal.is_file() and not (tmp_path / "t.take").exists()
    clip = torch.load(BUNDLED / "demo_take.pt", weights_only=True)
    frames, window = clip["imu"].shape[0], 50
    rc, out, err = cli(capsys, "bake", "--bvh", mocap / CMU, "--range", "--take", journal,
                       "--out", tmp_path / "o.blend", "--json")
    assert rc == 0, err[-1500:]
    baked = json.loads(out.strip().splitlines()[-1])
    # One pose per full window of the take: its frames 50..T, keyed on those frames.
    assert (baked["first_frame"], baked["last_frame"], baked["frames_baked"]) == (window, frames, frames - window + 1)
    with bpy.data.libraries.load(str(tmp_path / "o.blend")) as (saved, _):
        assert baked["action"] in saved.actions, saved.actions
    rc, out, err = cli(capsys, "replay", "--take", journal, "--seconds", 0.3, "--json")
    assert rc == 0, err[-1500:]
    replayed = json.loads(out.strip().splitlines()[-1])
    assert replayed["frames"] == frames and replayed["sites"] == list(clip["sites"]), replayed


@pytest.mark.slow   # subprocesses and signals, 6-17 s: the fast tier stays under 3 minutes
def test_replay_link_removes_its_links_on_sigterm(tmp_path):
    """Found: a replay stopped by a signal left PREFIX0... behind."""
    import signal
    import subprocess
    import sys
    dualpose = pathlib.Path(sys.executable).parent / "dualpose"
    journal = _journal_only(tmp_path / "t.take")
    prefix = tmp_path / "imu"
    proc = subprocess.Popen([str(dualpose), "replay", "--take", str(journal), "--link", str(prefix)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()   # the first link, once the ptys are open
        assert first.strip() == f"{prefix}0", proc.stderr.read()[-2000:] if proc.poll() is not None else first
        assert (tmp_path / "imu0").is_symlink()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert not any(tmp_path.glob("imu*")), list(tmp_path.glob("imu*"))


# --- item 1: bake --range lines up in time --------------------------------------------------------

def _variant(src, out, every=1, drop_first=0, reference=False):
    """A real BVH re-timed: every k-th frame (120 -> 60, 60 -> 30 fps), its first frames dropped,
    or a reference pose (every rotation 0, as cgspeed's T-pose frame) put first."""
    head, motion = src.read_text().split("MOTION", 1)
    lines = [ln for ln in motion.strip().split("\n")]
    ftime = float(lines[1].split(":")[1])
    rows = lines[2:][drop_first::every]
    if reference:
        names = [tok for ln in head.split("\n") if ln.split()[:1] == ["CHANNELS"] for tok in ln.split()[2:]]
        first = rows[0].split()
        rows.insert(0, " ".join(v if n.endswith("position") else "0" for n, v in zip(names, first, strict=True)))
    out.write_text(f"{head}MOTION\nFrames: {len(rows)}\nFrame Time: {ftime * every:.6f}\n" + "\n".join(rows) + "\n")
    return out


def _best_shift(blend, first, last):
    """The shift s (scene frames) that best fits the baked action at frame f to the source at f - s,
    on the sensed segments' world rotations; and the mean error there (degrees)."""
    import torch
    from dualpose.addon.blender import sampling
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    baked = obj.animation_data.action
    source = bpy.data.actions[baked["dualpose_source"]]
    bones = sorted({s.bone for s in obj.dualpose.sensors})
    frames = list(range(int(first + 0.999), int(last) + 1))
    got = sampling.sample_fast(obj, baked, bones, frames)[..., :3, :3]
    lo, hi = source.frame_range
    errors = {}
    for s in range(-8, 9):
        keep = [i for i, f in enumerate(frames) if lo <= f - s <= hi]
        want = sampling.sample_fast(obj, source, bones, [frames[i] - s for i in keep])[..., :3, :3]
        cos = (((got[keep].transpose(-1, -2) @ want).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
        errors[s] = float(torch.rad2deg(torch.acos(cos)).mean())
    best = min(errors, key=errors.get)
    return best, errors[best], errors[0]


@pytest.mark.parametrize("case", ["120-reference", "120-daz-reference", "120", "60", "60-reference", "30",
                                  "30-reference"])
def test_bake_range_lines_up_in_time(capsys, mocap, tmp_path, case):
    """Found: at 120 fps the baked range was 7 frames (58 ms) late, at 60 fps 1-2 frames: the
    dropped reference frames were counted in 60 Hz frames, and the causal output filter lagged."""
    import json
    cgspeed, cc3 = mocap / CMU, mocap / "cmu_iclone_cc3" / "002_01.bvh"
    bvh = {"120-reference": lambda p: shutil.copy(cgspeed, p) and p,
           "120-daz-reference": lambda p: shutil.copy(mocap / "cmu_daz_przestr" / "08_04.bvh", p) and p,
           "120": lambda p: _variant(cgspeed, p, drop_first=1),
           "60": lambda p: shutil.copy(cc3, p) and p,
           "60-reference": lambda p: _variant(cc3, p, reference=True),
           "30": lambda p: _variant(cc3, p, every=2),
           "30-reference": lambda p: _variant(cc3, p, every=2, reference=True)}[case](tmp_path / "clip.bvh")
    out = tmp_path / "range.blend"
    rc, stdout, err = cli(capsys, "bake", "--bvh", bvh, "--range", "--out", out, "--json")
    assert rc == 0, err[-1500:]
    summary = json.loads(stdout.strip().splitlines()[-1])
    fps = bpy.context.scene.render.fps
    best, at_best, at_zero = _best_shift(out, summary["first_frame"], summary["last_frame"])
    assert abs(best) / fps <= 1 / 60 + 1e-9, (case, best, at_best, at_zero)
    action = bpy.data.actions[summary["source_action"]]
    assert summary["last_frame"] <= action.frame_range[1]   # no key past the source's end


# --- item 2: a still pose stays put ------------------------------------------------------------------

@pytest.mark.slow   # 3-6 s: the fast tier stays under 3 minutes
def test_a_still_pose_stays_put_baked(capsys, mocap, tmp_path):
    """Found: the velocity head walked a held standing pose 1.07 m in 10 s (bake --range)."""
    import json

    from dualpose.addon.blender import sampling
    out = tmp_path / "still.blend"
    rc, stdout, err = cli(capsys, "bake", "--bvh", still_bvh(mocap, tmp_path / "still.bvh", 11), "--range",
                          "--out", out, "--json")
    assert rc == 0, err[-1500:]
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["root_motion"] == "heads" and summary["last_frame"] - summary["first_frame"] >= 600
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    frames = list(range(int(summary["first_frame"]), int(summary["last_frame"]) + 1))
    hips = sampling.sample_fast(obj, obj.animation_data.action, ["CC_Base_Hip"], frames)[:, 0, :3, 3]
    drift = (hips - hips[0]).norm(dim=-1).max()
    assert drift <= 0.020, float(drift)   # metres, over 10 s


@pytest.mark.slow
def test_a_still_pose_stays_put_live(mocap, tmp_path):
    """The same pose streamed as hub-bin bytes over a pty into `dualpose live` (the bundled model,
    root motion in world mode): once the T-pose of the calibration gave way to the pose, the shown
    pelvis moves at most 20 mm over 10 s."""
    import json
    import subprocess
    import sys

    import torch
    from dualpose.addon.core import take as takefile
    dualpose = pathlib.Path(sys.executable).parent / "dualpose"
    prefix, take = tmp_path / "imu", tmp_path / "still.take"
    live = subprocess.Popen([str(dualpose), "live", "--port", f"{prefix}0", "--protocol", "hub-bin", "--wait", "90",
                             "--seconds", "24", "--take", str(take), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # 10 s of T-pose (live calibrates in its first 2 s, however late a loaded machine starts it),
    # then 30 s of the pose, played once (a loop would put the T-pose frame back in)
    replay = subprocess.Popen([str(dualpose), "replay", "--bvh", str(still_bvh(mocap, tmp_path / "still.bvh", 30)),
                               "--protocol", "hub-bin", "--hold", "10", "--link", str(prefix)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lout, lerr = live.communicate(timeout=300)
    finally:
        replay.terminate()
        replay.communicate(timeout=60)
        live.kill()
    assert live.returncode == 0, lerr[-2000:]
    assert json.loads(lout.strip().splitlines()[-1])["calibrated"]
    tk = takefile.load(take)
    shown = tk["posed"] & torch.isfinite(tk["root"]).all(-1)
    times, root, pose = tk["time"][shown], tk["root"][shown], tk["pose"][shown].double()
    turned = (pose[1:] * pose[:-1]).sum(-1).abs().clamp(max=1).acos().amax(-1) > 1e-3   # the pose changed
    settled = int(turned.nonzero().max()) + 31 if bool(turned.any()) else 0   # 0.5 s after the last change
    times, root = times[settled:], root[settled:]
    assert float(times[-1] - times[0]) >= 10.0, float(times[-1] - times[0])
    still = times <= times[0] + 10.0
    drift = (root[still] - root[still][0]).norm(dim=-1).max()
    assert drift <= 0.020, float(drift)   # metres, over 10 s

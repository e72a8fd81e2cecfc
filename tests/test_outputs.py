"""The output rule (issue 33, items 1-4, 7, 10, 11): an output replaces only a file of its own
kind, a checkpoint only when asked, a bake never drops an earlier one, every output is checked
before any work, and a stopped synth keeps what it finished. Real CLI, real files."""
import pathlib
import shutil

import bpy
import pytest
from cli_helpers import cli, digest, failed

CMU = "cmu_cgspeed_mb/02_01.bvh"
ROOT = pathlib.Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "addon" / "data"

pytestmark = pytest.mark.usefixtures("registered")


@pytest.fixture
def others(mocap, tmp_path):
    """Files of other kinds where an output might go: a BVH, a .blend, a checkpoint, a clip."""
    made = {"bvh": tmp_path / "walk.bvh", "blend": tmp_path / "scene.blend", "checkpoint": tmp_path / "m.pt",
            "clip": tmp_path / "clip.pt"}
    shutil.copy(mocap / CMU, made["bvh"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(made["blend"]), copy=True)
    shutil.copy(BUNDLED / "dualpose.pt", made["checkpoint"])
    shutil.copy(BUNDLED / "demo_take.pt", made["clip"])
    return made


@pytest.mark.parametrize("flag", ["--json", "--root-plot"])
@pytest.mark.parametrize("kind", ["bvh", "blend", "checkpoint"])
def test_eval_never_replaces_a_file_of_another_kind(capsys, others, tmp_path, flag, kind):
    """Found: `eval --json OUT` / `--root-plot OUT` replaced a BVH, a .blend or a checkpoint, exit 0."""
    target = others[kind]
    if flag == "--root-plot":   # a chart is written as .svg: a file of another kind under that name
        target = target.rename(target.with_suffix(".svg"))
    before = digest(target)
    failed(capsys, 2, [flag, "exists and is", "give a new name"],
           "eval", "--data", BUNDLED / "demo_take.pt", flag, target)
    assert digest(target) == before


def test_eval_replaces_its_own_report(capsys, tmp_path):
    data = tmp_path / "clips"
    data.mkdir()
    shutil.copy(BUNDLED / "demo_take.pt", data / "take.pt")
    report = tmp_path / "report.json"
    report.write_text('{"reconstruction_mm": 1}')
    rc, _, err = cli(capsys, "eval", "--data", data, "--runs", 1, "--json", report)
    assert rc == 0, err[-1500:]
    assert '"reconstruction_mm": 1}' not in report.read_text()


def test_train_needs_force_or_resume_to_replace_a_checkpoint(capsys, others, tmp_path):
    """Found: `train --out M.pt` over a trained checkpoint replaced it, no backup, exit 0."""
    data = tmp_path / "clips"
    data.mkdir()
    before = digest(others["checkpoint"])
    failed(capsys, 2, ["a checkpoint is already there", "--resume", "--force"],
           "train", "--data", data, "--out", others["checkpoint"])
    assert digest(others["checkpoint"]) == before
    before = digest(others["clip"])   # a clip is not a checkpoint: never replaced, --force or not
    failed(capsys, 2, ["exists and is not a DualPose checkpoint"],
           "train", "--data", data, "--out", others["clip"], "--force")
    assert digest(others["clip"]) == before


def test_kinds_are_read_from_contents(others, tmp_path):
    from dualpose.addon.cli import outputs
    assert outputs.kind_of(others["checkpoint"]) == outputs.CHECKPOINT
    assert outputs.kind_of(others["blend"]) == outputs.BLEND
    assert outputs.kind_of(others["clip"]) is None and outputs.kind_of(others["bvh"]) is None
    (tmp_path / "r.json").write_text('{"a": [1, 2]}')
    (tmp_path / "broken.json").write_text('{"a": [1, ')
    (tmp_path / "c.svg").write_text('<?xml version="1.0"?>\n<svg xmlns="http://www.w3.org/2000/svg"></svg>')
    assert outputs.kind_of(tmp_path / "r.json") == outputs.REPORT
    assert outputs.kind_of(tmp_path / "broken.json") is None
    assert outputs.kind_of(tmp_path / "c.svg") == outputs.CHART


def test_bake_out_must_be_a_blend(capsys, mocap, tmp_path):
    """Found: `bake --out x.bvh` wrote a .blend under a .bvh name."""
    failed(capsys, 2, ["writes a .blend", "x.blend"],
           "bake", "--bvh", mocap / CMU, "--frame", 200, "--out", tmp_path / "x.bvh")
    assert not (tmp_path / "x.bvh").exists()


def test_a_second_bake_keeps_the_first(capsys, mocap, tmp_path):
    """Found: baking a .blend that held an earlier bake saved only the new one (the earlier had no user)."""
    first, second = tmp_path / "a.blend", tmp_path / "b.blend"
    rc, _, err = cli(capsys, "bake", "--bvh", mocap / CMU, "--frame", 200, "--frames", 5, "--out", first)
    assert rc == 0, err[-1500:]
    rc, _, err = cli(capsys, "bake", "--blend", first, "--frame", 150, "--frames", 5, "--out", second)
    assert rc == 0, err[-1500:]
    bpy.ops.wm.open_mainfile(filepath=str(second))
    baked = sorted(a.name for a in bpy.data.actions if "predicted" in a.name)
    assert len(baked) == 2, baked
    from dualpose.addon.blender import animdata  # the slotted-action module (Blender 4.5 and 5.0)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    frames = sorted(max(k.co.x for fc in animdata.fcurves(arm, bpy.data.actions[n]) for k in fc.keyframe_points)
                    for n in baked)
    assert frames == [160, 210], frames   # each bake's last key: its frame + 5 at 60 Hz (10 at 120 fps)


@pytest.mark.parametrize("command", ["synth", "bake", "eval"])
def test_a_name_too_long_is_one_line_before_any_work(capsys, mocap, tmp_path, command):
    """Found: a 300-character output name gave a Python traceback."""
    long = tmp_path / ("n" * 300)
    argv = {"synth": ("synth", "--bvh", mocap / CMU, "--out", long),
            "bake": ("bake", "--bvh", mocap / CMU, "--frame", 200, "--out", f"{long}.blend"),
            "eval": ("eval", "--data", BUNDLED / "demo_take.pt", "--json", f"{long}.json")}[command]
    failed(capsys, 2, ["bytes, more than a file name may be", "give a shorter name"], *argv)


@pytest.mark.parametrize("case", ["eval-json", "synth-out", "build-out"])
def test_every_output_place_is_checked_before_the_work(capsys, mocap, tmp_path, monkeypatch, case):
    """Found: `eval --json missing/r.json` failed with a raw errno after the whole evaluation; so
    did synth and build into a folder that cannot be made. Here the work would fail loudly if it
    began: the bundled model is made unreadable for eval, and Blender's tool for build."""
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    if case == "eval-json":
        from dualpose.addon.blender import sources
        monkeypatch.setattr(sources, "load_checkpoint", lambda *a: pytest.fail("the model loaded"))
        failed(capsys, 1, ["the folder", "missing", "does not exist"],
               "eval", "--data", BUNDLED / "demo_take.pt", "--json", tmp_path / "missing" / "r.json")
    elif case == "synth-out":
        failed(capsys, 1, ["--out", "is a file, not a folder"], "synth", "--bvh", mocap / CMU,
               "--out", blocker / "sub")
    else:
        from dualpose.addon.cli import package
        monkeypatch.setattr(package, "blender_ext", lambda: pytest.fail("the build began"))
        failed(capsys, 1, ["--out", "is a file, not a folder"], "build", "--out", blocker / "dist")


@pytest.mark.slow   # a subprocess stopped mid-run, 10-40 s
def test_sigterm_during_synth_keeps_the_finished_clips(mocap, tmp_path):
    """Found: SIGTERM during synth was swallowed (the run went on), or ended with a traceback that
    blamed a good file. Now: exit 143, one line, every finished clip whole, no partial file."""
    import signal
    import subprocess
    import sys
    import time

    import torch
    dualpose = pathlib.Path(sys.executable).parent / "dualpose"
    clips = []   # twelve copies of one real walk: more clips than the run can finish before the signal
    for k in range(12):
        clips.append(tmp_path / f"walk{k:02d}.bvh")
        shutil.copy(mocap / CMU, clips[-1])
    out = tmp_path / "clips"
    proc = subprocess.Popen([str(dualpose), "synth", "--bvh", *map(str, clips), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while not list(out.glob("*.pt")) and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(0.3)   # inside the next clip's import or synthesis
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    lines = [ln for ln in err.splitlines() if "error" in ln.lower() or "interrupted" in ln]
    assert proc.returncode == 143, err[-2000:]
    assert "Traceback" not in err and len(lines) == 1 and "clips written whole" in lines[0], err[-2000:]
    written = sorted(out.glob("*.pt"))
    assert 1 <= len(written) < len(clips)
    assert not [p for p in out.iterdir() if p.suffix != ".pt"], list(out.iterdir())   # no temporary left
    for path in written:
        assert torch.load(path, weights_only=True)["imu"].shape[0] > 0

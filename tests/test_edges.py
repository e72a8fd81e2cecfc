"""Edges a user meets (issue 23): outputs that are inputs, files replaced, messages that name
the cause. Each case runs the real CLI on real files in headless Blender."""
import hashlib
import pathlib
import shutil

import bpy
import pytest

CMU = "cmu_cgspeed_mb/02_01.bvh"
ROOT = pathlib.Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "addon" / "data"


@pytest.fixture(scope="module", autouse=True)
def registered():
    import dualpose
    dualpose.register()
    yield
    dualpose.unregister()


def cli(capsys, *argv):
    from dualpose.addon.cli import main
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def failed(capsys, code, words, *argv):
    """Run the CLI; assert the exit code and one error line holding every word."""
    rc, out, err = cli(capsys, *argv)
    errors = [ln for ln in err.splitlines() if "error:" in ln]
    assert rc == code, (rc, out[-500:], err[-1500:])
    assert "Traceback" not in err + out and len(errors) == 1, err[-1500:]
    for w in words:
        assert w.lower() in errors[0].lower(), errors[0]
    return errors[0]


def digest(path):
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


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

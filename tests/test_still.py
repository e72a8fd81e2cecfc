"""Still in, still out (issue 31, item 8): a standing pose held for 10 s gives a forecast that
stays within 20 mm of its own reconstruction at +30, offline and on the live tick; a walk is
never taken for a rest. Real BVH, the bundled model."""
import pytest
import torch
from dualpose.model.base import fk, skeleton, stillness
from dualpose.model.base.rotations import matrix_from_sixd
from dualpose.model.training import data
from mocap_edits import still_bvh

pytestmark = pytest.mark.usefixtures("registered")


@pytest.fixture(scope="module")
def still(mocap, tmp_path_factory, registered):
    from dualpose.addon.blender import sources
    clip = sources.clip_from_bvh(still_bvh(mocap, tmp_path_factory.mktemp("still") / "still.bvh", 10), 6)
    model, _ = sources.load_checkpoint(None)
    return model.eval(), clip


def _drift_mm(local):
    """Per window: the +30 forecast's mean joint distance from the window's current frame (mm)."""
    pos, _ = fk.canonical_fk(matrix_from_sixd(local))
    return (pos[:, -1] - pos[:, 0]).norm(dim=-1).mean(-1) * 1000.0


def test_a_held_pose_is_forecast_held_offline(still):
    model, clip = still
    windows = data.Windows([clip], model.sites, stride=10)
    x = windows.batch(list(range(len(windows))))[0]
    with torch.no_grad():
        drift = _drift_mm(model(x))
    assert len(windows) >= 50 and float(drift.max()) <= 20.0, drift.max()   # 54.5 mm before


@pytest.mark.slow   # 600 traced ticks, 5-15 s
def test_a_held_pose_is_forecast_held_on_the_live_tick(still):
    from dualpose.model.network.streaming import FastStreamingPredictor
    model, clip = still
    live = FastStreamingPredictor(model)
    assert live.steps is not None and live.traced   # the live forms of the output steps
    poses = [p for p in (live.push(f) for f in clip["imu"].float()) if p is not None]
    drift = _drift_mm(torch.stack(poses[::10]))
    assert len(poses) >= 500 and float(drift.max()) <= 20.0, drift.max()


def test_a_walk_is_never_a_rest(mocap, cmu_clip):
    """The hold never touches motion: no window of a real walk ends at rest, while the same
    walk's first frame held still does (the rule's bounds sit between the two)."""
    windows = data.Windows([cmu_clip], skeleton.layout(6), stride=1)
    x = windows.batch(list(range(len(windows))))[0]
    assert not bool(stillness.still_windows(x).any())
    held = x[:1, -1:].expand(1, x.shape[1], *x.shape[2:]).clone()
    held[..., 9:15] = 0.0   # a body at rest: no free acceleration, no turn
    assert bool(stillness.still_windows(held).all())


def test_hold_still_keeps_the_current_frame_only_where_at_rest():
    """smoothing.hold_still against a hand-made batch: window 0 at rest, window 1 moving."""
    from dualpose.model.output.smoothing import hold_still
    out = torch.randn(2, 31, 22, 6)
    x = torch.zeros(2, 50, 6, 15)
    x[1, -5:, 2, 12] = 1.0   # one sensor turning at 1 rad/s over the last frames
    held = hold_still(out, x)
    assert torch.equal(held[0], out[0, :1].expand(31, 22, 6)) and torch.equal(held[1], out[1])

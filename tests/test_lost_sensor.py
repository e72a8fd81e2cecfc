"""A sensor lost for longer than the forecast reaches (issue 32): the other five keep driving the body.

Through the real LiveSession on an explicit clock (robustness.run_session: the calibration hold, the
tick assembler's stale detection, the frame builder, polled every 4 ms), on the synthetic rig of
test_robustness (the pelvis turning slowly, the left forearm turning at 3 rad/s, the right knee
swinging 0.5 rad at 1 Hz) with DirectPredictor (each sensor drives its segment, so the clean run is
exact and any error is the gap's). One sensor is lost for 3 s from clip time 1 s.
"""
import pytest
import torch
from dualpose.addon.bench import robustness as rb
from dualpose.addon.core import session as live_session
from dualpose.addon.core.sim import perturb
from dualpose.model.base import skeleton
from dualpose.model.network.direct import DirectPredictor
from test_robustness import SITES, _record

LOSS, SECONDS = 1.0, 3.0
BACK = LOSS + SECONDS
LEFT_FOREARM, HEAD, RIGHT_SHANK = (skeleton.INDEX[j] for j in ("left_wrist", "head", "right_knee"))
RIGHT_LEG = [skeleton.INDEX[j] for j in ("right_knee", "right_ankle", "right_foot")]


@pytest.fixture(scope="module")
def program():
    return rb.Program([perturb.synth(_record(6.0))], SITES)


def _run(program, site):
    st = perturb.lose(program.stream(), SITES.index(site), LOSS, SECONDS)
    poses, session = rb.run_session(st, DirectPredictor(SITES), SITES, root_mode="in_place")
    _, per = rb.score(program, poses)
    return poses, session, per


def _turns(poses, lo, hi):
    """The largest joint turn (deg) between successive shown poses with clip times in [lo, hi)."""
    shown = [p[1] for p in poses if lo <= p[0] < hi]
    local = torch.stack(shown).double()
    rel = local[:-1].transpose(-1, -2) @ local[1:]
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return float(torch.rad2deg(torch.acos(cos)).max())


def test_the_other_sites_keep_following_their_sensors_while_one_is_lost(program):
    """The right shank's sensor is lost 3 s: past the forecast's 0.5 s the network keeps running on the
    other five (a pose every tick, none held), the left forearm and the head exact as in the clean run,
    the error only on the right leg, every pose finite."""
    poses, session, per = _run(program, "right_ankle")
    assert all(torch.isfinite(p[1]).all() for p in poses)
    t, err = per["time"], per["error"]
    during = (t >= LOSS + 0.7) & (t < BACK)          # past the forecast's reach
    assert int(during.sum()) > 120
    for j in (LEFT_FOREARM, HEAD):
        assert float(err[during, j].max()) < 1.0, skeleton.JOINTS[j]
    off = [j for j in range(len(skeleton.JOINTS)) if j not in RIGHT_LEG]
    assert float(err[during][:, off].max()) < 1.0
    assert float(err[during][:, RIGHT_LEG].mean()) > 10.0    # the lost shank is held: its limb carries the cost
    d = session.details()
    assert d["driven"] > 130 and d["filled"] == 30   # 3 s: 6 ticks held, 30 from the forecast, 144 driven


@pytest.mark.slow   # 2-9 s: the fast tier stays under 3 minutes
def test_no_joint_turns_more_than_45_deg_a_frame_at_the_loss_during_or_the_return(program):
    """The right shank swings 0.5 rad while its stand-in holds: on its return the shown pose turns toward
    the sensor at most 30 deg a tick; the left forearm's sensor lost 3 s while it turns at 3 rad/s: no
    pose held for 2.5 s then snapped forward. Neither the loss start, the switch from the forecast to
    the five, nor the return pops."""
    for site in ("right_ankle", "left_wrist"):
        poses, _, _ = _run(program, site)
        assert all(torch.isfinite(p[1]).all() for p in poses)
        assert _turns(poses, LOSS - 0.2, BACK + 1.0) <= 45.0, site
        assert _turns(poses, BACK - 0.1, BACK + 0.5) <= live_session.STEP_CAP_DEG + 0.5, site


def test_the_figure_is_back_to_clean_within_half_a_second_of_the_return_and_moved_on_the_way(program):
    """After the left forearm's sensor comes back the whole figure is exact again within 0.5 s, and in the
    0.5 s before its return the body was not a held pose: the pelvis kept turning with its sensor."""
    poses, _, per = _run(program, "left_wrist")
    t, err = per["time"], per["error"]
    back = (t >= BACK + 0.5) & (t < BACK + 1.4)
    assert int(back.sum()) > 40
    assert float(err[back].max()) < 1.0
    assert all(torch.isfinite(p[1]).all() for p in poses)
    before = [p[1][0] for p in poses if BACK - 0.5 <= p[0] < BACK - 0.1]   # the pelvis (root) rotation
    assert len(before) > 15   # a pose every tick, none held
    turned = torch.rad2deg(torch.acos(((before[0].transpose(-1, -2) @ before[-1]).diagonal().sum() - 1) / 2))
    assert float(turned) > 5.0   # 0.3 rad/s over 0.4 s: 6.9 deg

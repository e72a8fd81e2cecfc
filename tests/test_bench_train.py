"""`dualpose bench train` and the faster training step (issue 31, item 1): the step's loss on a
fixed batch against the straightforward maths the step used before, each faster part against
the form it replaced, and the bench's figures consistent with themselves."""
import json

import pytest
import torch
from dualpose.model.base import dataset, fk, skeleton
from dualpose.model.base.constants import FUTURE, WINDOW
from dualpose.model.base.rotations import matrix_from_axis_angle, matrix_from_sixd
from dualpose.model.network import networks
from dualpose.model.output.sensed import sensed_joints
from dualpose.model.root import translation
from dualpose.model.training import augment, data, loss, mirror, train

SITES = list(skeleton.layout(6))
JOINTS = sensed_joints(SITES)


def _take():
    from dualpose.addon.core import paths
    return dataset.load_clip(paths.bundled("demo_take.pt"))


# --- the straightforward forms: what train.py computed before, written out again ---

def reference_pose_loss(out, rot, pos, rot_weight, sensed):
    """Eq. 25 through fk.canonical_fk, the 6D term, the sensed segments' global rotations."""
    mats = matrix_from_sixd(out)
    pred, glob = fk.canonical_fk(mats)
    pos_loss = ((pred - pos) ** 2).sum(-1).mean()
    total = pos_loss + rot_weight * ((mats - rot) ** 2).sum((-1, -2)).mean()
    weight, joints, truth = sensed
    return total + weight * ((glob[..., joints, :, :] - truth) ** 2).sum((-1, -2)).mean(), pos_loss


def reference_windows(clip, ids):
    """The windows of one long clip, cut one by one as data.Windows.batch did with a Python loop."""
    order = [clip["sites"].index(s) for s in SITES]
    imu, rot = clip["imu"][:, order].float(), clip["rotations"].float()
    pos = fk.canonical_fk(rot)[0]
    labels = torch.cat((clip["contact"].float(), clip["root_velocity"].float()), -1)
    frames = list(range(WINDOW - 1, imu.shape[0] - FUTURE))
    cut = [(imu[f - WINDOW + 1:f + 1], rot[f:f + FUTURE + 1], pos[f:f + FUTURE + 1], labels[f:f + FUTURE + 1])
           for f in (frames[i] for i in ids)]
    return [torch.stack(parts) for parts in zip(*cut, strict=True)]


def reference_batch_loss(r, model, clip, ids, g):
    """The old step's loss: cut, mirror half with mirror.mirror and the FK of the mirrored rotations,
    noise, the sensed truth by FK, the network, reference_pose_loss and the root loss."""
    x, rot, pos, labels = reference_windows(clip, ids)
    contact, vel = labels[..., :2], labels[..., 2:]
    flip = torch.rand(x.shape[0], generator=g) < 0.5
    x[flip], rot[flip] = mirror.mirror(x[flip], rot[flip], SITES)
    pos[flip] = fk.canonical_fk(rot[flip])[0]
    contact[flip], vel[flip] = translation.mirror_labels(contact[flip], vel[flip])
    x = augment.corrupt_windows(x, g)
    measured = (r.sensed_weight, JOINTS, fk.canonical_fk(rot)[1][..., JOINTS, :, :])
    pred, p_contact, p_vel = model(x, root=True)
    total, pos_loss = reference_pose_loss(pred, rot, pos, r.rot_weight, measured)
    return total + translation.root_loss(p_contact, p_vel, contact, vel)[0], pos_loss


@pytest.fixture(scope="module")
def bench_setup():
    from dualpose.addon.bench import train as bench
    return bench.setup()


def test_the_fixed_batch_loss_is_unchanged(bench_setup):
    """The step's loss (training path: the trunk's last frames only, the one-node FK loss, the
    gathered and sign-mirrored windows) equals the old path's on the same batch to 1e-5, the
    network evaluated the old way too (without autograd: every frame, folded attention)."""
    from dualpose.addon.bench import train as bench
    r, model, windows, joints, _ = bench_setup
    ids, g = bench.fixed_batch(r, windows, r.batch)
    batch = train.assemble(r, windows, ids, g, joints)
    new, new_pos = train.batch_loss(r, model(batch[0], root=True), *batch[1:], joints)
    with torch.no_grad():
        old, old_pos = reference_batch_loss(r, model, _take(), ids.tolist(), bench.fixed_batch(r, windows, r.batch)[1])
    assert abs(new.item() - old.item()) <= 1e-5 and abs(new_pos.item() - old_pos.item()) <= 1e-5
    assert 0.1 < old.item() < 10   # a real loss, not a trivially equal zero


def test_the_fixed_batch_gradient_is_unchanged(bench_setup):
    """The hand-written backward of the loss and of the trunk's column products: every weight's
    gradient on the fixed batch within 1e-4 of its scale against the reference maths' autograd."""
    from dualpose.addon.bench import train as bench
    r, model, windows, joints, _ = bench_setup
    ids, g = bench.fixed_batch(r, windows, r.batch)
    batch = train.assemble(r, windows, ids, g, joints)
    x, rot, pos, contact, vel, truth = batch
    grads = []
    for which in ("new", "reference"):
        model.zero_grad(set_to_none=True)
        out = model(x, root=True)
        if which == "new":
            value, _ = train.batch_loss(r, out, *batch[1:], joints)
        else:
            value = reference_pose_loss(out[0], rot, pos, r.rot_weight, (r.sensed_weight, joints, truth))[0] \
                + translation.root_loss(out[1], out[2], contact, vel)[0]
        value.backward()
        grads.append({k: p.grad.clone() for k, p in model.named_parameters()})
    for k, a in grads[0].items():
        b = grads[1][k]
        assert (a - b).abs().max() <= 1e-4 * b.abs().max() + 1e-9, k
    model.zero_grad(set_to_none=True)


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
def test_pose_terms_match_canonical_fk_and_their_gradient_checks():
    torch.manual_seed(0)
    out = torch.randn(2, 3, 22, 6, dtype=torch.float64, requires_grad=True)
    rot = matrix_from_sixd(torch.randn(2, 3, 22, 6, dtype=torch.float64))
    pos = torch.randn(2, 3, 22, 3, dtype=torch.float64)
    truth = matrix_from_sixd(torch.randn(2, 3, len(JOINTS), 6, dtype=torch.float64))
    mats = matrix_from_sixd(out)
    p, glob = fk.canonical_fk(mats, offsets=fk.canonical_offsets(torch.float64))
    want = torch.stack([((p - pos) ** 2).sum(), ((mats - rot) ** 2).sum(),
                        ((glob[..., JOINTS, :, :] - truth) ** 2).sum()])
    got = loss.pose_terms(out, rot, pos, truth, JOINTS)
    assert torch.allclose(got, want, rtol=1e-12, atol=0)
    assert torch.autograd.gradcheck(lambda o: loss.pose_terms(o, rot, pos, truth, JOINTS), (out,))
    assert torch.autograd.gradcheck(lambda o: loss.pose_terms(o, rot, pos), (out,))


def test_column_matmuls_gradient_checks_and_refuses_overlaps():
    torch.manual_seed(0)
    w = torch.randn(7, 12, dtype=torch.float64, requires_grad=True)
    a = torch.randn(2, 3, 7, dtype=torch.float64, requires_grad=True)
    b = torch.randn(2, 5, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda w, a, b: networks.column_matmuls(w, ((0, 4), (9, 12)), a, b), (w, a, b))
    with pytest.raises(ValueError):
        networks.column_matmuls(w, ((0, 5), (4, 12)), a, b)


@pytest.mark.parametrize("arch,layers,root", [("dual", 1, "imu"), ("dual", 3, True), ("seq", 1, False)])
def test_the_training_trunk_gives_the_heads_what_the_full_trunk_does(arch, layers, root):
    torch.manual_seed(0)
    net = networks.build_model(networks.model_config(arch=arch, layers=layers, sensors=6, root=root))
    x = torch.randn(5, WINDOW, 6, 15)
    tail = net.trunk(x)
    with torch.no_grad():
        full = net.trunk(x)
    assert tail.shape[1] == net.head.tail and full.shape[1] == WINDOW
    assert (tail - full[:, -net.head.tail:]).abs().max() < 1e-5
    if root:
        got, want = net.forward_root(x), None
        with torch.no_grad():
            want = net.forward_root(x)
        assert all((a - b).abs().max() < 1e-5 for a, b in zip(got, want, strict=True))


def test_training_batch_gives_the_old_assembly_exactly():
    """Gathered windows, mirrored by index and sign, with the kept sensed globals: exactly the cut,
    mirror.mirror, FK and mirror_labels of before, a short padded clip included."""
    take = _take()
    short = {k: (v[:60] if torch.is_tensor(v) and v.shape[:1] == take["imu"].shape[:1] else v) for k, v in take.items()}
    clips = [take, short]
    windows = data.Windows(clips, SITES, stride=1, pad_short=True, globals_of=JOINTS)
    plain = data.Windows(clips, SITES, stride=1, pad_short=True)
    ids = torch.tensor(list(range(0, len(windows), 3)) + [len(windows) - 1])
    x, rot, pos, _ = windows.batch(ids)
    for k, i in enumerate(ids.tolist()):   # batch() is the old loop's cut
        ci, f = windows.index[i]
        w = windows.imu[ci][max(f - WINDOW + 1, 0):f + 1]
        w = torch.cat((w[:1].expand(WINDOW - w.shape[0], *w.shape[1:]), w)) if w.shape[0] < WINDOW else w
        assert torch.equal(x[k], w) and torch.equal(rot[k], windows.rot[ci][f:f + FUTURE + 1])
    contact, vel = windows.root_batch(ids)
    flip = torch.arange(len(ids)) % 3 != 1
    x[flip], rot[flip] = mirror.mirror(x[flip], rot[flip], SITES)
    pos[flip] = fk.canonical_fk(rot[flip])[0]
    contact[flip], vel[flip] = translation.mirror_labels(contact[flip], vel[flip])
    truth = fk.canonical_fk(rot)[1][..., JOINTS, :, :]
    for w in (windows, plain):   # kept globals, or the FK of the batch
        got = w.training_batch(ids, flip, JOINTS)
        for want, have in zip((x, rot, pos, contact, vel, truth), got, strict=True):
            assert want.shape == have.shape and torch.equal(want, have)
    straight = windows.training_batch(ids, None, ())
    assert straight[-1] is None and torch.equal(straight[0], windows.batch(ids)[0])


def test_noise_and_mirror_draw_in_the_old_order():
    """assemble() draws the mirror's coin flips, then the noise, from the step's generator, as the
    old step did: the same generator state gives the same augmented windows."""
    from dualpose.addon.bench import train as bench
    r = train.Recipe(**bench.RECIPE)
    windows = data.Windows([_take()], SITES, stride=1, pad_short=True, globals_of=JOINTS)
    ids = torch.arange(0, 64)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    got = train.assemble(r, windows, ids, g1, JOINTS)[0]
    flip = torch.rand(64, generator=g2) < 0.5
    x = windows.training_batch(ids, flip, JOINTS)[0]
    assert torch.equal(got, augment.corrupt_windows(x, g2))
    assert torch.equal(torch.rand(3, generator=g1), torch.rand(3, generator=g2))


def test_sensed_truth_of_a_turned_pelvis():
    """pose_loss's sensed term by hand through the new loss: a 30 degree pelvis turn costs
    4 (1 - cos 30) on every sensed segment."""
    rot = matrix_from_axis_angle(torch.randn(2, 31, 22, 3) * 0.3)
    pos, glob = fk.canonical_fk(rot)
    turned = rot.clone()
    turned[:, :, 0] = matrix_from_axis_angle(torch.tensor([0.0, 0.0, torch.pi / 6])) @ rot[:, :, 0]
    from dualpose.model.base.rotations import sixd_from_matrix
    out = sixd_from_matrix(turned)
    measured = (1.0, JOINTS, glob[..., JOINTS, :, :])
    total, _ = train.pose_loss(out, rot, pos, rot_weight=0.0, sensed=measured)
    plain, _ = train.pose_loss(out, rot, pos, rot_weight=0.0)
    assert abs(float(total - plain) - 4 * (1 - 3 ** 0.5 / 2)) < 1e-5


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
@pytest.mark.usefixtures("registered")   # the CLI looks for a user-folder torch, as in Blender
def test_bench_train_smoke(capsys):
    """`bench train --json`: the stages are the step's parts (their means add up to its mean), the
    rates follow from the step time and the batch, and the fixed batch's loss is the one the old
    maths gives on the same network and windows."""
    from dualpose.addon.bench import train as bench
    from dualpose.addon.cli import main
    capsys.readouterr()
    assert main(["bench", "train", "--runs", "3", "--threads", "1", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = out["threads"]
    assert [row["threads"] for row in rows] == [1, 2] and out["train"]["finite"]
    for row in rows:
        assert [s["stage"] for s in row["stages"]] == list(train.STAGES)
        total = sum(s["mean_ms"] for s in row["stages"])
        assert abs(total - row["step_ms"]["mean"]) <= 0.01 * row["step_ms"]["mean"] + 0.05
        assert abs(sum(s["share"] for s in row["stages"]) - 1) < 1e-3
        assert abs(row["windows_per_s"] - 64 / (row["step_ms"]["mean"] / 1e3)) <= 0.01 * row["windows_per_s"] + 0.2
        assert abs(row["steps_per_s"] - 1e3 / row["step_ms"]["mean"]) <= 0.001 + 0.002 * row["steps_per_s"]
        assert 0 < row["step_ms"]["median"] <= row["step_ms"]["p90"]
    assert out["windows_per_s"] == {"1": rows[0]["windows_per_s"], "2": rows[1]["windows_per_s"]}
    r, model, windows, _, _ = bench.setup()   # the same network and windows, rebuilt
    ids = torch.tensor(out["fixed_batch"]["windows"])
    assert torch.equal(ids, bench.fixed_batch(r, windows, r.batch)[0])
    g = torch.Generator().manual_seed(out["fixed_batch"]["seed"])
    with torch.no_grad():
        want, _ = reference_batch_loss(r, model, _take(), ids.tolist(), g)
    assert abs(out["fixed_batch"]["loss"] - want.item()) <= 1e-5


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
@pytest.mark.usefixtures("registered")
def test_bench_train_text_and_baseline(capsys):
    """Without --json: a [train] section; --baseline times a commit's step beside today's."""
    from dualpose.addon.cli import main
    capsys.readouterr()
    assert main(["bench", "train", "--runs", "1", "--threads", "1"]) == 0
    text = capsys.readouterr().out
    assert "[train]" in text and "windows_per_s" in text
    assert main(["bench", "train", "--runs", "2", "--threads", "1", "--baseline", "HEAD", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["threads"][0]
    assert row["baseline"]["commit"] == "HEAD" and row["baseline"]["speedup"] > 0
    assert row["baseline"]["windows_per_s"] > 0


def test_one_validation_pass_gives_both_figures(bench_setup):
    """validate_both: the pose and root figures of validate and validate_root from one forward."""
    _, model, _, _, _ = bench_setup
    windows = data.Windows([_take()], SITES, stride=5)
    both = train.validate_both(model, windows, "cpu", 16, root=True)
    assert both == (train.validate(model, windows, "cpu", 16), train.validate_root(model, windows, "cpu", 16))
    assert train.validate_both(model, windows, "cpu", 16)[1] is None

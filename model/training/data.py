"""Dataset clips -> training windows; the subject-grouped split; motion kinds."""
import pathlib
import random
import re

import torch

from ..base import accfilter, fk, skeleton
from ..base.constants import FUTURE, WINDOW
from ..base.errors import DualPoseError
from . import mirror

# The project's validation subjects, never trained on by the bundled model or Table 1: whole
# performers over six motion kinds (docs/benchmarks.md): CMU 8 (walks), 9 (runs, a navigation
# walk), 10 (kicks), 3 (uneven-terrain walks, CC3 rig), 55 (a whirling dance, FBX-made rig) and the
# HDM05 actor dg (floor work, squats, reaching, kicks, hops, a jog).
VAL_SUBJECTS = ("cmu8", "cmu9", "cmu10", "cmu3", "cmu55", "hdm_dg")
MIN_HISTORY = 20   # frames a padded short training clip must have before a window's last frame


def clip_files(dirs):
    files = []
    for d in dirs:
        d = pathlib.Path(d)
        if d.is_file():
            files.append(d)
        elif d.is_dir():
            files.extend(sorted(d.rglob("*.pt")))
        else:
            raise DualPoseError(f"data folder not found: {d}")
    if not files:
        raise DualPoseError(f"no .pt clips in {', '.join(map(str, dirs))}: run `dualpose synth` first")
    return files


def subject_of(source):
    """Group key so every clip of one performer lands on one side of the split.

    CMU trials are named SS_TT (or SSS_TT for iClone): both copies of 02_01 share
    subject 2. acLSTM dance/martial files are one performer per style. The salsa partners
    (CMU 60 and 61, and acLSTM's salsa, which is CMU 60) danced together: one group. HDM05
    clips are HDM_<actor>_<motion>_...: one group per actor.
    """
    stem = pathlib.Path(str(source.get("file", ""))).stem
    m = re.match(r"^hdm_([a-z]+)_", stem, re.IGNORECASE)
    if m:
        return f"hdm_{m.group(1).lower()}"
    m = re.match(r"^0*(\d+)_\d+", stem)
    if m:
        subject = f"cmu{int(m.group(1))}"
        return "salsa" if subject in SALSA else subject
    m = re.match(r"^([a-z]+)_\d+$", stem)
    if m:
        return m.group(1)
    m = ACCAD.match(stem)
    return f"accad_{m.group(1).lower()}" if m else stem


SALSA = ("cmu60", "cmu61")
# ACCAD's Open Motion Project: <performer>_<take code>_<name>, e.g. Male2_B3_Walk, Male2_E1_JabLeft
ACCAD = re.compile(r"^((?:fe)?male\d+)_([a-z]+)(\d*)_", re.IGNORECASE)
# Motion kinds, for a validation set that measures more than one style and for per-kind
# figures: CMU subjects by the CMU index, a few trials by their own description.
KINDS = ("walk", "run", "kicks_sports", "everyday", "floor", "salsa", "indian", "modern")
_SUBJECT_KIND = {"cmu1": "kicks_sports", "cmu3": "walk", "cmu5": "modern", "cmu6": "kicks_sports",
                 "cmu8": "walk", "cmu9": "run", "cmu10": "kicks_sports", "cmu11": "kicks_sports",
                 "cmu13": "everyday", "cmu35": "walk", "cmu36": "walk", "cmu37": "walk", "cmu38": "walk",
                 "cmu39": "walk", "cmu49": "floor", "cmu55": "modern", "cmu62": "everyday", "salsa": "salsa",
                 "indian": "indian", "martial": "kicks_sports"}
_TRIAL_KIND = {"cmu2": {1: "walk", 2: "walk", 3: "run", 4: "kicks_sports", 5: "kicks_sports",
                        6: "kicks_sports", 7: "kicks_sports", 8: "kicks_sports", 9: "kicks_sports",
                        10: "everyday"},
               "cmu9": {12: "walk"}, "cmu35": {t: "run" for t in range(17, 27)}, "cmu38": {3: "run"},
               "cmu13": {t: "kicks_sports" for t in (10, 11, 13, 14, 15, 16, 32, 39, 40, 41, 42)}}
# HDM05 motion names (HDM_<actor>_<motion>_...), by their start
_HDM_KIND = (("lieDown", "floor"), ("depositFloor", "floor"), ("sitDown", "floor"), ("squat", "everyday"),
             ("grab", "everyday"), ("deposit", "everyday"), ("kick", "kicks_sports"), ("throw", "kicks_sports"),
             ("jog", "run"), ("run", "run"), ("elbowToKnee", "kicks_sports"), ("hop", "kicks_sports"),
             ("jump", "kicks_sports"), ("rotateArms", "kicks_sports"), ("sneak", "walk"), ("walk", "walk"))


# ACCAD takes by their code (the mocap README's fifth batch): A1-A4 standing, A5-A7 boxes, A8-A12
# floor, A13-A15 skips; B walks and C runs, those carrying a box or crouching everyday; D, E, G and
# the long forms martial arts.
_ACCAD_EVERYDAY = {"A": range(1, 8), "B": (19, 20, 21, 24, 25), "C": (20, 22, 23, 26, 27)}


def _accad_kind(letter, number):
    letter = letter.upper()
    if number in _ACCAD_EVERYDAY.get(letter, ()):
        return "everyday"
    if letter == "A":
        return "floor" if 8 <= number <= 12 else "kicks_sports"
    return {"B": "walk", "C": "run"}.get(letter, "kicks_sports")


def kind_of(source):
    """The motion kind of a clip (one of KINDS), or "other" for a name the tables do not know."""
    stem = pathlib.Path(str(source.get("file", ""))).stem
    accad = ACCAD.match(stem)
    if accad:
        return _accad_kind(accad.group(2), int(accad.group(3) or 0))
    subject = subject_of(source)
    if subject.startswith("hdm_"):
        motion = stem.split("_", 2)[2] if stem.count("_") >= 2 else ""
        return next((k for start, k in _HDM_KIND if motion.lower().startswith(start.lower())), "other")
    m = re.match(r"^0*\d+_0*(\d+)", stem)
    trial = int(m.group(1)) if m else None
    return _TRIAL_KIND.get(subject, {}).get(trial) or _SUBJECT_KIND.get(subject, "other")


def split_by_subject(clips, val_fraction=0.1, seed=0, val_subjects=None):
    """Indices (train, val): whole subjects go to validation until it holds >= val_fraction of
    frames; or exactly ``val_subjects`` (subject_of keys) when given, the split that stays put."""
    groups = {}
    for i, c in enumerate(clips):
        groups.setdefault(subject_of(c["source"]), []).append(i)
    if val_subjects:
        val = [i for k in val_subjects for i in groups.get(k, [])]
        train = [i for i in range(len(clips)) if i not in set(val)]
        if not train or not val:
            raise DualPoseError(f"validation subjects {list(val_subjects)}: need clips of them and of others "
                                f"(subjects here: {sorted(groups)})")
        return train, val
    keys = sorted(groups)
    random.Random(seed).shuffle(keys)
    size = {k: sum(clips[i]["imu"].shape[0] for i in groups[k]) for k in keys}
    total = sum(size.values())
    val, frames = [], 0
    for k in keys:   # whole subjects, skipping any that would overshoot by half again
        if frames >= val_fraction * total:
            break
        if frames + size[k] <= 1.5 * val_fraction * total and len(val) + len(groups[k]) < len(clips):
            val.extend(groups[k])
            frames += size[k]
    if not val and len(keys) > 1:   # every subject is big: hold out the smallest
        val = list(groups[min(keys, key=size.get)])
    train = [i for i in range(len(clips)) if i not in set(val)]
    if not train or not val:
        raise DualPoseError("need clips of at least two subjects to split train/validation by subject")
    return train, val


class Windows:
    """All (clip, frame) windows of a set of clips: 50 frames in, 1 + 30 frames of targets.

    Every clip's frames are stored in one tensor per kind (IMU, local rotations, positions, root
    labels), so a batch of windows is one gather each: the frame numbers of every window at once
    (``batch``, ``training_batch``), no Python loop over windows."""

    def __init__(self, clips, sites, stride=1, pad_short=False, acc_lowpass=0.0, globals_of=()):
        """pad_short: a clip too short for a full window (but with MIN_HISTORY frames of history)
        still gives windows, its history padded with its first frame (training only).
        acc_lowpass: the model's input filter (model/base/accfilter.py), over each whole clip.
        globals_of: joints whose true global rotations (canonical FK) are kept for
        ``training_batch`` (the sensed segments; their mirror twins are kept too)."""
        imu, rot, pos, labels, glob = [], [], [], [], []
        self.index, last, first, start = [], [], [], 0
        keep = sorted(set(globals_of) | {skeleton.INDEX[mirror.twin(skeleton.JOINTS[j])] for j in globals_of})
        self._glob_column = {j: k for k, j in enumerate(keep)}
        for ci, c in enumerate(clips):
            order = [c["sites"].index(s) for s in sites]
            imu.append(accfilter.inputs(c["imu"][:, order].float(), acc_lowpass))
            rot.append(c["rotations"].float())
            p, g = fk.canonical_fk(rot[-1])
            pos.append(p)
            glob.append(g[:, keep])
            labels.append(_root_labels(c))
            t = c["imu"].shape[0]
            frames = range(MIN_HISTORY - 1 if pad_short and t < WINDOW + FUTURE else WINDOW - 1, t - FUTURE, stride)
            self.index.extend((ci, f) for f in frames)
            last.extend(start + f for f in frames)
            first.extend(start for _ in frames)
            start += t
        lengths = [x.shape[0] for x in imu]
        n, j = len(sites), len(skeleton.JOINTS)
        self._imu = torch.cat(imu) if imu else torch.zeros(0, n, 15)
        self._rot = torch.cat(rot) if rot else torch.zeros(0, j, 3, 3)
        self._pos = torch.cat(pos) if pos else torch.zeros(0, j, 3)
        self._glob = torch.cat(glob) if glob else torch.zeros(0, len(keep), 3, 3)
        self._labels = torch.cat(labels) if labels else torch.zeros(0, 5)
        del imu, rot, pos, glob, labels
        # the per-clip tensors, as before: views of the one tensor
        self.imu, self.rot, self.pos, self.labels = (list(t.split(lengths)) for t in
                                                     (self._imu, self._rot, self._pos, self._labels))
        self._last = torch.tensor(last, dtype=torch.long)
        self._first = torch.tensor(first, dtype=torch.long)
        self._back = torch.arange(1 - WINDOW, 1)
        self._ahead = torch.arange(FUTURE + 1)
        self._mirror = _MirrorSigns(sites, keep)

    def __len__(self):
        return len(self.index)

    def _frames(self, ids):
        """(history frames [B, 50], future frames [B, 31], last frames [B]) of windows ``ids``,
        as rows of the stored tensors: a short clip's history repeats its first frame."""
        ids = torch.as_tensor(ids, dtype=torch.long)
        last = self._last[ids]
        history = torch.maximum(last[:, None] + self._back, self._first[ids][:, None])
        return history, last[:, None] + self._ahead, last

    def batch(self, ids):
        """(imu [B, 50, N, 15], rot [B, 31, J, 3, 3], pos [B, 31, J, 3], prev pos [B, J, 3])."""
        history, future, last = self._frames(ids)
        return self._imu[history], self._rot[future], self._pos[future], self._pos[last - 1]

    def root_batch(self, ids):
        """Root-motion targets of the same windows: (contact [B, 31, 2], velocity [B, 31, 3])."""
        y = self._labels[self._frames(ids)[1]]
        return y[..., :2], y[..., 2:]

    def training_batch(self, ids, flip=None, joints=()):
        """What a training step reads of windows ``ids``: (imu, rot, pos, contact, velocity, the
        true global rotations [B, 31, len(joints), 3, 3] of ``joints`` or None), the windows where
        ``flip`` [B] is True mirrored left/right. The mirror is mirror.mirror's reflection (and
        translation.mirror_labels') done inside the gather, by index and sign, which gives exactly
        its values; the canonical skeleton is symmetric, so the mirrored positions and global
        rotations are the twins' reflected, the FK of the mirrored rotations."""
        history, future, _ = self._frames(ids)
        m = self._mirror
        kept = bool(joints) and all(j in self._glob_column for j in joints)
        cols = torch.tensor([self._glob_column[j] for j in joints] if kept else [], dtype=torch.long)
        if flip is None or not bool(flip.any()):
            x, rot, pos, labels = self._imu[history], self._rot[future], self._pos[future], self._labels[future]
            truth = self._glob[future][:, :, cols] if kept else None
        else:
            f = flip[:, None]
            hist, fut = history[:, :, None], future[:, :, None]

            def gather(table, frames, straight, mirrored, sign):   # each window's own row order and signs
                order = torch.where(f, mirrored, straight)[:, None, :]
                scale = torch.where(flip.reshape(-1, *[1] * sign.dim()), sign, 1.0)[:, None, None]
                return table[frames, order] * scale

            x = gather(self._imu, hist, m.site_ids, m.sites, m.imu)
            rot = gather(self._rot, fut, m.joint_ids, m.joints, m.rot)
            pos = gather(self._pos, fut, m.joint_ids, m.joints, m.pos)
            labels = self._labels[future][..., m.label_ids] * torch.where(f, m.label_signs, 1.0)[:, None]
            labels = torch.where(f[:, :, None], labels, self._labels[future])
            truth = None
            if kept:
                twins = torch.tensor([self._glob_column[m.twin_joint[j]] for j in joints], dtype=torch.long)
                truth = gather(self._glob, fut, cols, twins, m.rot)
        if joints and not kept:   # not kept at construction: the FK of the (mirrored) windows
            truth = fk.canonical_fk(rot)[1][:, :, list(joints)]
        return x, rot, pos, labels[..., :2], labels[..., 2:], truth


class _MirrorSigns:
    """mirror.mirror's reflection (M = diag(-1, 1, 1)) as index permutations and sign patterns:
    M R M flips the signs of R's entries (0, 1), (0, 2), (1, 0), (2, 0); M a flips a's x; -M w
    flips w's y and z; the twin sites and joints trade places."""

    def __init__(self, sites, kept):
        m = torch.tensor([-1.0, 1.0, 1.0])
        rot = m[:, None] * m[None, :]
        self.sites = torch.tensor(mirror.permutation(list(sites)))
        self.site_ids = torch.arange(len(sites))
        self.joints = torch.tensor(mirror.permutation(skeleton.JOINTS))
        self.joint_ids = torch.arange(len(skeleton.JOINTS))
        self.twin_joint = dict(enumerate(self.joints.tolist()))
        self.imu = torch.cat((rot.flatten(), m, -m))
        self.rot = rot
        self.pos = m
        self.label_ids = [1, 0, 2, 3, 4]               # the feet's contacts swap, the velocity's x flips
        self.label_signs = torch.tensor([1.0, 1.0, -1.0, 1.0, 1.0])


def _root_labels(clip):
    """[T, 5]: contact (2) and root velocity (3) labels; NaN where a clip has none (hand-made)."""
    t = clip["imu"].shape[0]
    if "contact" not in clip or "root_velocity" not in clip:
        return torch.full((t, 5), float("nan"))
    return torch.cat((clip["contact"].float(), clip["root_velocity"].float()), -1)


def check_sites(clips, sites):
    for c in clips:
        missing = [s for s in sites if s not in c["sites"]]
        if missing:
            raise DualPoseError(f"clip {c['source'].get('file')} has no sensor on {missing}: synthesize it "
                                f"with a layout of {len(sites)} sensors")


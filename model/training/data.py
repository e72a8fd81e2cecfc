"""Dataset clips -> training windows; the subject-grouped split; motion kinds."""
import pathlib
import random
import re

import torch

from ..base import accfilter, fk
from ..base.constants import FUTURE, WINDOW
from ..base.errors import DualPoseError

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
    """All (clip, frame) windows of a set of clips: 50 frames in, 1 + 30 frames of targets."""

    def __init__(self, clips, sites, stride=1, pad_short=False, acc_lowpass=0.0):
        """pad_short: a clip too short for a full window (but with MIN_HISTORY frames of history)
        still gives windows, its history padded with its first frame (training only).
        acc_lowpass: the model's input filter (model/base/accfilter.py), over each whole clip."""
        self.imu, self.rot, self.pos, self.labels = [], [], [], []
        self.index = []
        for ci, c in enumerate(clips):
            order = [c["sites"].index(s) for s in sites]
            self.imu.append(accfilter.inputs(c["imu"][:, order].float(), acc_lowpass))
            self.rot.append(c["rotations"].float())
            self.pos.append(fk.canonical_fk(c["rotations"].float())[0])
            self.labels.append(_root_labels(c))
            t = c["imu"].shape[0]
            first = MIN_HISTORY - 1 if pad_short and t < WINDOW + FUTURE else WINDOW - 1
            self.index.extend((ci, f) for f in range(first, t - FUTURE, stride))

    def __len__(self):
        return len(self.index)

    def batch(self, ids):
        """(imu [B, 50, N, 15], rot [B, 31, J, 3, 3], pos [B, 31, J, 3], prev pos [B, J, 3])."""
        x, r, p, prev = [], [], [], []
        for i in ids:
            ci, f = self.index[i]
            w = self.imu[ci][max(f - WINDOW + 1, 0):f + 1]
            x.append(torch.cat((w[:1].expand(WINDOW - w.shape[0], *w.shape[1:]), w)) if w.shape[0] < WINDOW else w)
            r.append(self.rot[ci][f:f + FUTURE + 1])
            p.append(self.pos[ci][f:f + FUTURE + 1])
            prev.append(self.pos[ci][f - 1])
        return torch.stack(x), torch.stack(r), torch.stack(p), torch.stack(prev)


    def root_batch(self, ids):
        """Root-motion targets of the same windows: (contact [B, 31, 2], velocity [B, 31, 3])."""
        y = torch.stack([self.labels[ci][f:f + FUTURE + 1] for ci, f in (self.index[i] for i in ids)])
        return y[..., :2], y[..., 2:]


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


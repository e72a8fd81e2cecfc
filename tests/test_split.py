"""Subjects and motion kinds: the split keeps performers whole, the validation set spans kinds."""
import collections

import pytest
import torch
from dualpose.model.training import data


def src(name):
    return {"file": f"/x/{name}"}


@pytest.mark.parametrize("name, subject, kind", [
    ("cmu_daz_przestr/08_04.bvh", "cmu8", "walk"),
    ("cmu_iclone_cc3/002_03.bvh", "cmu2", "run"),
    ("cmu_daz_salsa_metres/61_04_scaled.bvh", "salsa", "salsa"),
    ("cmu_daz_aclstm/salsa_03.bvh", "salsa", "salsa"),          # acLSTM's salsa is CMU 60
    ("cmu_daz_pfnn/35_20.bvh", "cmu35", "run"),
    ("cmu_daz_pfnn/35_01.bvh", "cmu35", "walk"),
    ("hdm05_asfamc/HDM_bk_lieDownFloor_002_120.amc", "hdm_bk", "floor"),
    ("hdm05_asfamc/HDM_bk_sneak2StepsLStart_006_120.AMC", "hdm_bk", "walk"),
    ("hdm05_asfamc/HDM_mm_jogLeftCircle4StepsRstart_001_120.amc", "hdm_mm", "run"),
    ("cmu_daz_aclstm/indian_07.bvh", "indian", "indian"),
    ("accad_male2_bvh/Male2_B3_Walk.bvh", "accad_male2", "walk"),       # ACCAD: performer, take code
    ("accad_male2_bvh/Male2_C20_RunToPickupBox.bvh", "accad_male2", "everyday"),
    ("accad_male2_bvh/Male2_C3_Run.bvh", "accad_male2", "run"),
    ("accad_male2_bvh/Male2_A9_Lie.bvh", "accad_male2", "floor"),
    ("accad_male2_bvh/Male2_A2_Sway.bvh", "accad_male2", "everyday"),
    ("accad_male2_bvh/Male2_Extended_1.bvh", "accad_male2", "kicks_sports"),
    ("holdout/Female1_B3_Walk.bvh", "accad_female1", "walk"),
    ("mystery.bvh", "mystery", "other"),
])
def test_subject_and_kind(name, subject, kind):
    assert data.subject_of(src(name)) == subject
    assert data.kind_of(src(name)) == kind


@pytest.mark.parametrize("path, licence", [
    ("../shared/mocap/accad_male2_bvh/Male2_B3_Walk.bvh", "CC-BY"), ("elsewhere/Female1_A1_Stand.bvh", "CC-BY"),
    ("../shared/mocap/hdm05_asfamc/HDM_bd_squat1Reps_001_120.amc", "CC-BY-SA"),
    ("../shared/mocap/bandai_namco_nc/dataset-1_bow_active_001.bvh", "CC-BY-NC"),
    ("../shared/mocap/cmu_daz_przestr/08_04.bvh", "CMU"), ("male_walk.bvh", "CMU")])
def test_licence_of_each_source(path, licence):
    from dualpose.model.base import dataset
    assert dataset.licence_tag(path) == licence
    assert licence == "CMU" or licence in dataset.ATTRIBUTION


def _clips(names_frames):
    return [{"source": src(n), "imu": torch.zeros(f, 1, 15)} for n, f in names_frames]


def test_salsa_partners_stay_on_one_side():
    clips = _clips([("60_07_scaled.bvh", 500), ("61_02_scaled.bvh", 500), ("salsa_01.bvh", 500),
                    ("08_01.bvh", 500), ("10_01.bvh", 500)])
    for seed in range(10):
        train, val = data.split_by_subject(clips, val_fraction=0.2, seed=seed)
        sides = {data.subject_of(clips[i]["source"]): i in val for i in range(len(clips))}
        salsa = {i in val for i in range(3)}
        assert len(salsa) == 1, (seed, sides)


def test_validation_subjects_span_kinds(mocap):
    """The fixed validation subjects, over every clip the mocap folder holds of them: at least four
    kinds, none above 35 % of the frames."""
    seconds = collections.Counter()
    names = [p for p in mocap.rglob("*") if p.suffix.lower() in (".bvh", ".amc")
             and data.subject_of({"file": str(p)}) in data.VAL_SUBJECTS and "bandai" not in str(p)]
    for p in names:
        with open(p, errors="replace") as f:   # BVH: its header; AMC: its frame lines at 120 fps
            text = f.read()
        if "Frames:" in text:
            s = int(text.split("Frames:")[1].split()[0]) * float(text.split("Frame Time:")[1].split()[0])
        else:
            s = sum(1 for ln in text.splitlines() if ln.strip().isdigit()) / 120
        seconds[data.kind_of({"file": str(p)})] += s
    total = sum(seconds.values())
    assert len(seconds) >= 4 and "other" not in seconds, seconds
    assert max(seconds.values()) <= 0.35 * total, {k: round(v / total, 2) for k, v in seconds.items()}

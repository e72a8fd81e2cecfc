"""One clip of each rig family in ../shared/mocap, for the tests that run a path on every family."""


FAMILIES = {   # one clip of each rig family in ../shared/mocap (README: S1, S2, S3, S4, S8, S9, S6, S10)
    "cmu_cgspeed": "cmu_cgspeed_mb/02_01.bvh",
    "cc3": "cmu_iclone_cc3_extra/006_09.bvh",
    "cc3_rl_boneroot": "cmu_iclone_cc3/002_03.bvh",
    "daz_friendly": "cmu_daz_przestr/09_03.bvh",
    "daz21": "cmu_daz21_humanrobotgym/62_18.bvh",
    "blender_exported_cmu": "cmu_fbx2bvh_isaacgym/49_08.bvh",
    "bandai": "bandai_namco_nc/dataset-1_dash_active_001.bvh",
    "mixamo_named": "cmu_cgspeed_mb/02_01.bvh",
    "accad": "accad_male2_bvh/Male2_B9_WalkTurnLeft90.bvh",   # S10, 30 fps, a zero pose that is no T-pose
}


def mixamo_names(obj):
    """The CMU cgspeed rig with Mixamo's bone names (its spine renamed to Mixamo's three)."""
    rename = {"LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Spine2"}
    for bone in list(obj.data.bones):
        bone.name = "mixamorig:" + rename.get(bone.name, bone.name)

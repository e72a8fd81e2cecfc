"""The canonical skeleton the model predicts: 22 joints, SMPL body topology.

Rest pose is a T-pose in Blender's world frame (Z up, character facing -Y,
its left on +X), in metres, with the pelvis at the origin.
"""

JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
INDEX = {name: i for i, name in enumerate(JOINTS)}

# Rest offsets from each joint's parent, metres (an average adult, T-pose).
OFFSETS = (
    (0.0, 0.0, 0.0),        # pelvis
    (0.09, 0.0, -0.08),     # left_hip
    (-0.09, 0.0, -0.08),    # right_hip
    (0.0, 0.0, 0.11),       # spine1
    (0.0, 0.0, -0.40),      # left_knee
    (0.0, 0.0, -0.40),      # right_knee
    (0.0, 0.0, 0.13),       # spine2
    (0.0, 0.0, -0.41),      # left_ankle
    (0.0, 0.0, -0.41),      # right_ankle
    (0.0, 0.0, 0.06),       # spine3
    (0.0, -0.12, -0.05),    # left_foot
    (0.0, -0.12, -0.05),    # right_foot
    (0.0, 0.0, 0.21),       # neck
    (0.08, 0.0, 0.12),      # left_collar
    (-0.08, 0.0, 0.12),     # right_collar
    (0.0, 0.0, 0.10),       # head
    (0.10, 0.0, 0.03),      # left_shoulder
    (-0.10, 0.0, 0.03),     # right_shoulder
    (0.27, 0.0, 0.0),       # left_elbow
    (-0.27, 0.0, 0.0),      # right_elbow
    (0.25, 0.0, 0.0),       # left_wrist
    (-0.25, 0.0, 0.0),      # right_wrist
)

# Joints that end a chain get a segment direction from this table (no child).
LEAF_DIRECTIONS = {
    "head": (0.0, 0.0, 1.0),
    "left_foot": (0.0, -1.0, 0.0),
    "right_foot": (0.0, -1.0, 0.0),
    "left_wrist": (1.0, 0.0, 0.0),
    "right_wrist": (-1.0, 0.0, 0.0),
}

# Primary child used for each joint's segment direction.
SEGMENT_CHILD = {
    "pelvis": "spine1", "spine1": "spine2", "spine2": "spine3", "spine3": "neck",
    "neck": "head", "left_hip": "left_knee", "right_hip": "right_knee",
    "left_knee": "left_ankle", "right_knee": "right_ankle",
    "left_ankle": "left_foot", "right_ankle": "right_foot",
    "left_collar": "left_shoulder", "right_collar": "right_shoulder",
    "left_shoulder": "left_elbow", "right_shoulder": "right_elbow",
    "left_elbow": "left_wrist", "right_elbow": "right_wrist",
}

# IMU sites: site name -> canonical joint whose segment carries the sensor.
# "chest" is in no fixed layout; it is there for hand-made layouts.
SITE_SEGMENT = {
    "pelvis": "pelvis",
    "head": "head",
    "left_wrist": "left_elbow",      # on the forearm, just above the wrist
    "right_wrist": "right_elbow",
    "left_ankle": "left_knee",      # strapped on the shank, just above the ankle
    "right_ankle": "right_knee",
    "left_upper_arm": "left_shoulder",
    "right_upper_arm": "right_shoulder",
    "left_thigh": "left_hip",
    "right_thigh": "right_hip",
    "chest": "spine3",
    "left_shoulder": "left_collar",
    "right_shoulder": "right_collar",
}

LAYOUTS = {
    6: ("pelvis", "head", "left_wrist", "right_wrist", "left_ankle", "right_ankle"),
    8: ("pelvis", "head", "left_wrist", "right_wrist", "left_ankle", "right_ankle",
        "left_upper_arm", "right_upper_arm"),
    10: ("pelvis", "head", "left_wrist", "right_wrist", "left_ankle", "right_ankle",
         "left_upper_arm", "right_upper_arm", "left_thigh", "right_thigh"),
    12: ("pelvis", "head", "left_wrist", "right_wrist", "left_ankle", "right_ankle",
         "left_upper_arm", "right_upper_arm", "left_thigh", "right_thigh",
         "left_shoulder", "right_shoulder"),
}

# Where along its segment a site sits (0 = joint, 1 = child joint) and how far
# out from the bone axis towards the body surface, metres.
SITE_PLACEMENT = {
    "pelvis": (0.3, 0.10), "head": (0.5, 0.09), "left_wrist": (0.8, 0.03),
    "right_wrist": (0.8, 0.03), "left_ankle": (0.85, 0.05), "right_ankle": (0.85, 0.05),
    "left_upper_arm": (0.5, 0.05), "right_upper_arm": (0.5, 0.05),
    "left_thigh": (0.5, 0.07), "right_thigh": (0.5, 0.07), "chest": (0.5, 0.12),
    "left_shoulder": (0.7, 0.06), "right_shoulder": (0.7, 0.06),
}


def layout(n):
    """Site names of the n-sensor layout (6, 8, 10 or 12)."""
    if n not in LAYOUTS:
        raise ValueError(f"no {n}-sensor layout; choose one of {sorted(LAYOUTS)}")
    return LAYOUTS[n]

# Which way from the bone axis a site's sensor sits, in its segment's canonical
# T-pose frame (left +X, facing -Y, up +Z), perpendicular to the segment: sacrum, forehead, shin...
SITE_OUTWARD = {
    "pelvis": (0.0, 1.0, 0.0), "head": (0.0, -1.0, 0.0), "chest": (0.0, -1.0, 0.0),
    "left_wrist": (0.0, 0.0, 1.0), "right_wrist": (0.0, 0.0, 1.0),
    "left_ankle": (0.0, -1.0, 0.0), "right_ankle": (0.0, -1.0, 0.0),
    "left_upper_arm": (0.0, 0.0, 1.0), "right_upper_arm": (0.0, 0.0, 1.0),
    "left_thigh": (0.0, -1.0, 0.0), "right_thigh": (0.0, -1.0, 0.0),
    "left_shoulder": (0.0, 0.0, 1.0), "right_shoulder": (0.0, 0.0, 1.0),
}

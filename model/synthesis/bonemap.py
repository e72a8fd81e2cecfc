"""Map an armature's bones onto the canonical 22-joint skeleton (pure Python).

A canonical joint is a pivot; it maps to the Blender bone whose HEAD sits at
that pivot (canonical ``left_knee`` -> the shank bone, e.g. CMU ``LeftLeg``).

Limbs, neck and head are found by name (a side-token normaliser plus one
synonym table); pelvis and spine come from the tree: pelvis is the common
ancestor of the two thighs, the chest is the common ancestor of the two upper
arms, and spine1..3 are spread over the bones between them. When names fail,
a topology/geometry fallback finds the five extremities instead.

Choices worth knowing:
* CC3: pelvis is ``CC_Base_Pelvis`` (the thighs hang from it, so it carries the
  pelvis tilt on top of ``CC_Base_Hip``); spine1..3 = Waist, Spine01, Spine02;
  neck = NeckTwist01.
* Short spines share a bone: with two spine bones (Daz abdomen/chest, Bandai
  Spine/Chest) spine3 = spine2 = the chest, so the "chest" site lands on the
  bone the collars hang from; with one bone all three share it. This is the
  only sharing allowed.
* Optional joints (None when absent): neck, collars, feet (toes).
* Rigify: only ``DEF-`` bones are used; their ``ORG-`` parents are followed
  to the matching ``DEF-`` bone, and ``.001`` limb segments are ignored.
"""
import math
import re

from ..base.skeleton import JOINTS, SITE_SEGMENT

REQUIRED = ("pelvis", "spine1", "head") + tuple(
    f"{s}_{j}" for j in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist") for s in ("left", "right"))

# Sided roles, parent to child; each lists the name cores that may mean it.
# A core listed for two roles (foot, shoulder) goes to the upper one first:
# the shallowest match wins, so SMPL left_ankle/left_foot and CMU
# LeftFoot/LeftToeBase both come out right.
LEG = (
    ("hip", ("upleg", "thigh", "upperleg", "hip", "femur")),
    ("knee", ("leg", "shin", "calf", "lowerleg", "knee", "tibia")),
    ("ankle", ("ankle", "foot")),
    ("foot", ("toebase", "toe", "toes", "ball", "foot")),
)
ARM = (
    ("collar", ("collar", "clavicle", "shoulder")),
    ("shoulder", ("shoulder", "arm", "upperarm", "shldr", "humerus")),
    ("elbow", ("forearm", "lowerarm", "elbow", "radius")),
    ("wrist", ("wrist", "hand")),
)
NECK = ("neck", "neck01", "necktwist01", "lowerneck")
HEAD = ("head",)

# Rig-specific prefixes that carry no meaning (namespaces like "mixamorig:" go too).
PREFIXES = ("def-", "cc_base_", "j_bip_", "m_avg_", "f_avg_", "smplx_")
SIDES = {"l": "left", "left": "left", "r": "right", "right": "right"}
CENTRE = {"c", "center", "centre"}
ALL_CORES = {c for _, cores in LEG + ARM for c in cores}
FIX = ("assign the bones by hand in the DualPose panel (Assign Bones by Hand) and save the .blend: "
       "`--blend` then uses that map")


class BoneMapError(ValueError):
    """Joints or sites that could not be mapped; ``missing`` lists them."""

    def __init__(self, missing, what="canonical joints", reason=None):
        self.missing = list(missing)
        head = reason or f"could not map {what}: {', '.join(self.missing)}"
        super().__init__(f"{head}; {FIX}")


def split_name(name):
    """(side or None, core) from a bone name, e.g. 'mixamorig:LeftForeArm' -> ('left', 'forearm')."""
    name = name.rsplit(":", 1)[-1]
    for p in PREFIXES:
        if name.lower().startswith(p):
            name = name[len(p):]
            break
    tokens = []
    for part in re.split(r"[\s_.\-]+", name):
        tokens += re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", part)
    side, core = None, []
    for t in tokens:
        low = t.lower()
        if low in SIDES and side is None:
            side = SIDES[low]
        elif low not in CENTRE:
            core.append(low)
    core = "".join(core)
    # all-lowercase 'lthigh' / 'rfemur' (ASF style): a bare l/r in front of a known core
    if side is None and len(core) > 2 and core[0] in "lr" and core[1:] in ALL_CORES:
        side, core = SIDES[core[0]], core[1:]
    return side, core


class Tree:
    """Parents, children, heads and tails of the bones, plus a few tree queries."""

    def __init__(self, bones):
        bones = list(bones)
        orig = {b[0]: b[1] for b in bones}
        if any(b[0].startswith("DEF-") for b in bones):  # Rigify: deform bones only
            bones = [b for b in bones if b[0].startswith("DEF-")]
        self.names = [b[0] for b in bones]
        keep = set(self.names)
        self.head = {b[0]: tuple(b[2]) for b in bones}
        self.tail = {b[0]: tuple(b[3]) for b in bones}
        self.parent = {n: self._kept_parent(n, orig, keep) for n in self.names}
        self.children = {n: [] for n in self.names}
        for n in self.names:
            if self.parent[n] is not None:
                self.children[self.parent[n]].append(n)

    @staticmethod
    def _kept_parent(name, orig, keep):
        # Rigify parents DEF bones to ORG bones; ORG-x stands for DEF-x.
        p, seen = orig.get(name), {name}
        while p is not None and p not in seen:
            seen.add(p)
            if p in keep and p != name:
                return p
            twin = "DEF-" + p[4:] if p.startswith("ORG-") else None
            if twin in keep and twin != name:
                return twin
            p = orig.get(p)
        return None

    def ancestors(self, n):
        """n, its parent, ..., the root."""
        out = []
        while n is not None and n not in out:
            out.append(n)
            n = self.parent.get(n)
        return out

    def depth(self, n):
        return len(self.ancestors(n))

    def is_below(self, n, top):
        return top in self.ancestors(n)

    def lca(self, a, b):
        up = self.ancestors(a)
        for n in self.ancestors(b):
            if n in up:
                return n
        return None

    def path(self, top, n):
        """Bones from just below top down to n."""
        out = []
        for a in self.ancestors(n):
            if a == top:
                return out[::-1]
            out.append(a)
        return None

    def size(self, n):
        return 1 + sum(self.size(c) for c in self.children[n])

    def length(self, n):
        return math.dist(self.head[n], self.tail[n])


def spread_spine(tree, pelvis, chest, jm):
    """spine1..3 from the bones between pelvis and chest (chest included)."""
    top = tree.lca(pelvis, chest)
    chain = tree.path(top, chest) if top is not None and chest != top else []
    chain = [b for b in chain if b != pelvis]
    if not chain:
        return
    n = len(chain)
    jm["spine1"] = chain[0]
    jm["spine2"] = chain[n // 2] if n >= 3 else chain[-1]
    jm["spine3"] = chain[-1]


def neck_and_head(tree, chest, arm_tops, jm):
    """Neck/head by name below the chest, else follow the biggest non-arm branch up."""
    def named(cores, below):
        hits = [b for b in tree.names if split_name(b)[0] is None and split_name(b)[1] in cores
                and b != chest and tree.is_below(b, below)]
        return min(hits, key=tree.depth) if hits else None

    head = named(HEAD, chest)
    if head is None:
        kids = [c for c in tree.children[chest] if not any(tree.is_below(a, c) for a in arm_tops)]
        if not kids:
            return
        n = max(kids, key=tree.size)
        while len(tree.children[n]) == 1:  # head = first fork or leaf (face bones fork off it)
            n = tree.children[n][0]
        head = n
    neck = named(NECK, chest)
    if neck is None or not tree.is_below(head, neck) or neck == head:
        path = tree.path(chest, head) or [head]
        neck = path[0] if path[0] != head else None
    jm["head"], jm["neck"] = head, neck


def by_names(tree):
    """Sided limb joints from names: {'left_knee': bone, ...}; missing ones absent."""
    found = {}
    for side in ("left", "right"):
        cands = {}
        for b in tree.names:
            s, core = split_name(b)
            if s == side:
                cands.setdefault(core, []).append(b)
        for chain in (LEG, ARM):
            used, prev = set(), None
            for role, cores in chain:
                hits = [b for c in cores for b in cands.get(c, ())
                        if b not in used and (prev is None or tree.is_below(b, prev))]
                if hits:
                    prev = min(hits, key=tree.depth)
                    used.add(prev)
                    found[f"{side}_{role}"] = prev
    return found


def by_topology(tree):
    """Sided limb joints from tree shape and rest positions (T- or A-pose, Z up)."""
    leaves = [n for n in tree.names if not tree.children[n]]
    if len(leaves) < 5:
        raise BoneMapError(REQUIRED, reason=f"not a humanoid armature: only {len(leaves)} chain end(s)")
    pts = [p for n in tree.names for p in (tree.head[n], tree.tail[n])]
    zlo, zhi = min(p[2] for p in pts), max(p[2] for p in pts)
    tall = (zhi - zlo) or 1.0
    end = tree.tail
    low = sorted(leaves, key=lambda n: end[n][2])
    foot1 = low[0]
    # second foot: the lowest leaf that splits from the first well above the floor
    foot2 = next((n for n in low[1:] if tree.head[tree.lca(foot1, n) or foot1][2] > zlo + 0.35 * tall), None)
    rest = [n for n in leaves if n not in (foot1, foot2)]
    if foot2 is None or len(rest) < 3:
        raise BoneMapError(REQUIRED, reason="not a humanoid armature: no pair of legs found")
    pelvis = tree.lca(foot1, foot2)
    rest = [n for n in rest if not tree.is_below(n, foot1) and n not in tree.ancestors(foot2)]
    hand1, hand2 = max(rest, key=lambda n: end[n][0]), min(rest, key=lambda n: end[n][0])
    chest = tree.lca(hand1, hand2)
    pz = tree.head[pelvis][2]
    if (chest is None or chest == pelvis or tree.is_below(pelvis, chest)
            or min(end[hand1][2], end[hand2][2]) < pz or hand1 == hand2):
        raise BoneMapError(REQUIRED, reason="not a humanoid armature: no arms above the hips")
    # facing: toes point forward; +Y toes means the character's left is -X
    ydir = sum(end[f][1] - tree.head[tree.parent[f] or f][1] for f in (foot1, foot2))
    left_x = -1.0 if ydir > 0 else 1.0
    found = {}
    for leaf, other in ((foot1, foot2), (foot2, foot1)):
        path = tree.path(pelvis, leaf)
        if len(path) < 3:
            raise BoneMapError(REQUIRED, reason="not a humanoid armature: legs too short")
        # thigh + shank are the longest consecutive pair; then ankle, then toe
        i = max(range(len(path) - 1), key=lambda k: tree.length(path[k]) + tree.length(path[k + 1]))
        side = "left" if (end[leaf][0] - end[other][0]) * left_x > 0 else "right"
        found[f"{side}_hip"], found[f"{side}_knee"] = path[i], path[i + 1]
        if i + 2 < len(path):
            found[f"{side}_ankle"] = path[i + 2]
        if i + 3 < len(path):
            found[f"{side}_foot"] = path[i + 3]
    for leaf, other in ((hand1, hand2), (hand2, hand1)):
        path = tree.path(chest, leaf)
        # the wrist is the first fork (fingers) or the chain end
        w = next((k for k, b in enumerate(path) if len(tree.children[b]) != 1), len(path) - 1)
        if w < 2:
            raise BoneMapError(REQUIRED, reason="not a humanoid armature: arms too short")
        side = "left" if (end[leaf][0] - end[other][0]) * left_x > 0 else "right"
        found[f"{side}_wrist"], found[f"{side}_elbow"] = path[w], path[w - 1]
        found[f"{side}_shoulder"] = path[w - 2]
        if w >= 3:
            found[f"{side}_collar"] = path[w - 3]
    return found


def _named_cause(limbs):
    """The error when neither names nor shape found the limbs: the limbs that the names found
    say which are absent (a rig without legs is not "no arms above the hips")."""
    absent = [f"{side} {limb}" for limb, chain in (("leg", LEG), ("arm", ARM)) for side in ("left", "right")
              if not any(f"{side}_{role}" in limbs for role, _ in chain)]
    if not (limbs and absent):
        return None   # the shape's own reason stands
    return BoneMapError(REQUIRED, reason=f"not a humanoid armature: no {', no '.join(absent)} "
                        "(no bones named or shaped like them; DualPose needs both arms and both legs)")


def detect(bones):
    """Canonical joint -> bone name (None for optional joints that are absent).

    ``bones``: (name, parent_name_or_None, head_xyz, tail_xyz) in armature space.
    Raises BoneMapError when a required joint cannot be found.
    """
    tree = Tree(bones)
    if not tree.names:
        raise BoneMapError(REQUIRED, reason="not a humanoid armature: no bones")
    limbs = by_names(tree)
    if not all(k in limbs for k in REQUIRED if k not in ("pelvis", "spine1", "head")):
        try:
            limbs = by_topology(tree)
        except BoneMapError as exc:
            raise (_named_cause(limbs) or exc) from None
    jm = dict.fromkeys(JOINTS)
    jm.update(limbs)
    pelvis = tree.lca(jm["left_hip"], jm["right_hip"])
    chest = tree.lca(jm["left_shoulder"], jm["right_shoulder"])
    if pelvis is not None and chest is not None:
        jm["pelvis"] = pelvis
        spread_spine(tree, pelvis, chest, jm)
        tops = [jm[f"{s}_collar"] or jm[f"{s}_shoulder"] for s in ("left", "right")]
        neck_and_head(tree, chest, tops, jm)
    missing = [j for j in REQUIRED if jm.get(j) is None]
    if missing:
        raise BoneMapError(missing)
    return jm


def sites_from_map(jointmap, sites):
    """IMU site -> bone name via skeleton.SITE_SEGMENT; BoneMapError lists unmapped sites."""
    out, missing = {}, []
    for site in sites:
        bone = jointmap.get(SITE_SEGMENT.get(site))
        if bone is None:
            missing.append(site)
        else:
            out[site] = bone
    if missing:
        raise BoneMapError(missing, what="IMU sites")
    return out

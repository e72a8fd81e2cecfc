"""Where the pipeline's inputs come from: ONE mocap file (BVH, FBX, ASF/AMC) -> armature/clip path,
ONE .blend armature lookup and ONE checkpoint loader, shared by the CLI, the operators, the demo and
the benchmarks."""
import pathlib

import bpy

from ...model.base.errors import DualPoseError
from ..core import paths, torch_env

BUNDLED = "dualpose.pt"


def empty_scene(fps=None):
    """Factory settings with an empty scene; ``fps`` sets the scene rate."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    if fps:
        scene.render.fps, scene.render.fps_base = int(round(fps)), 1.0
    return scene


def armature_from_bvh(path, layout=None, asf=None):
    """(armature, source fps) in a fresh scene running at the clip's rate, from a BVH, an FBX (by
    its name, as armature_from_fbx) or an AMC (with ``asf``, or the skeleton beside it); ``layout``
    places that many virtual IMUs."""
    from . import mocap, sensors
    empty_scene()
    obj, fps = mocap.import_mocap(path, asf)
    if not mocap.is_fbx(path):   # an FBX's scene keeps the rate its importer set (29.97 too)
        obj.users_scene[0].render.fps, obj.users_scene[0].render.fps_base = int(round(fps)), 1.0
    if layout:
        sensors.place(obj, layout)
    return obj, fps


def armature_from_fbx(path, layout=None):
    """(armature, source fps) from an FBX through Blender's own importer (blender/mocap.py: its
    one animated armature, in metres), then the same bone mapping and sensor placement as a BVH's."""
    from . import mocap
    if not mocap.is_fbx(path):
        raise DualPoseError(f"{pathlib.Path(path).name} is not an .fbx file: give an FBX (or use --bvh)")
    return armature_from_bvh(path, layout)


def clip_from_bvh(path, layout=6, progress=None, recipe=None, asf=None):
    """A synthesized clip (docs/dataset.md) from a BVH, FBX or AMC file, with its source and licence;
    ``source["root_motion"]`` is False for a file whose root never moves (motion in place)."""
    from ...model.base import dataset
    from . import synth
    obj, fps = armature_from_bvh(path, layout, asf)
    source = {"file": str(path), "licence": dataset.licence_tag(path)}
    try:
        return synth.synthesize(obj, fps=fps, progress=progress, recipe=recipe, source=source)
    except DualPoseError as exc:   # a clip too short once its reference frames are dropped: name the file
        if pathlib.Path(path).stem in str(exc):
            raise
        raise DualPoseError(f"{pathlib.Path(path).name}: {exc}") from None


def armature_from_blend(blend, name):
    """Open ``blend`` and return its armature object ``name``, or say which armatures it has."""
    blend = pathlib.Path(blend)
    if not blend.is_file():
        raise DualPoseError(f"file not found: {blend}")
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    names = [o.name for o in bpy.data.objects if o.type == "ARMATURE"]
    if not name:   # one armature (a live run's ghost of it aside): no name needed
        ghost = " ghost"   # live.GHOST_SUFFIX (live.py loads the whole live loop: not imported for this)
        mains = [n for n in names if not (n.endswith(ghost) and n[:-len(ghost)] in names)]
        if len(mains) != 1:
            raise DualPoseError(f"{blend} holds {len(mains)} armatures" + (f" ({', '.join(mains)})" if mains else "")
                                + (": pass --armature NAME" if mains else ": add one, or open another file"))
        name = mains[0]
    obj = bpy.data.objects.get(name)
    if obj is None or obj.type != "ARMATURE":
        raise DualPoseError(f"no armature '{name}' in {blend}; armatures there: {names} (pass --armature NAME)")
    from . import sensors
    sensors.sync_offsets(obj)   # Empties moved by hand in the saved file
    return obj


def bundled_path():
    return paths.bundled(BUNDLED)


def resolve(path=None):
    """The checkpoint file: ``path``, or the bundled one."""
    p = pathlib.Path(path) if path else bundled_path()
    if not p.is_file():
        if path:
            raise DualPoseError(f"checkpoint not found: {p}")
        raise DualPoseError(f"no model: the bundled checkpoint {p.name} is missing; pass --model FILE "
                            "(train one with `dualpose train`)")
    return p


def load_checkpoint(path=None, sites=None, device="cpu"):
    """(PoseModel, checkpoint dict) from ``path`` or the bundled checkpoint (weights_only)."""
    torch_env.require_torch()
    from ...model.network import checkpoint
    return checkpoint.load(resolve(path), sites=sites, device=device)


def load_model(path=None, sites=None, device="cpu"):
    return load_checkpoint(path, sites, device)[0]

"""Real mocap files rewritten for a test (no bpy, no torch)."""


def still_bvh(mocap, path, seconds):
    """A real standing pose (the first frame of CC3 002_01, 60 fps) held for ``seconds``."""
    head, motion = (mocap / "cmu_iclone_cc3" / "002_01.bvh").read_text().split("MOTION", 1)
    row = motion.strip().split("\n")[2]
    frames = int(seconds * 60)
    path.write_text(f"{head}MOTION\nFrames: {frames}\nFrame Time: 0.016667\n" + "\n".join([row] * frames) + "\n")
    return path

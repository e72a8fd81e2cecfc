"""`dualpose bench live`: 6 sensors at 60 Hz through pseudo-terminals into the live loop.

The emulator runs in a child process (plain Python: devices/ and model/constants, no torch), as real sensors would:
outside DualPose's interpreter, so it does not share our GIL. The loop runs the bundled
model (or the checkpoint given; ``direct=True``: no network) on its inference worker thread
and, when bpy is importable, poses the default avatar on the main thread. Latency is per
tick, from the arrival of the sample that completed it to the pose being applied;
main_thread_ms is the time each pump holds the main thread; ui_load_ms adds a simulated
viewport redraw of that many ms after each pump (loop.busy: C drawing, the GIL released; with
ui_load_gil, Python drawing that holds it).
"""
import os
import pathlib
import resource
import subprocess
import sys
import time

from ...model.base.constants import RATE

_CHILD = r"""
import importlib.util, math, sys
root = sys.argv[1]
spec = importlib.util.spec_from_file_location("dualpose", root + "/__init__.py", submodule_search_locations=[root])
pkg = importlib.util.module_from_spec(spec); sys.modules["dualpose"] = pkg; spec.loader.exec_module(pkg)
from dualpose.addon.core.devices import emulator   # loads no torch or bpy: devices/ and model/constants
from dualpose.model.base.constants import G, RATE
protocol, per_port, seconds, n = sys.argv[2], sys.argv[3] == "1", float(sys.argv[4]), 6
frames = []
for k in range(int(10 * RATE)):  # 10 s of motion, looped: every sensor turning at its own rate
    row = []
    for s in range(n):
        a = 0.02 * k * (s + 1)
        row.append(((math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)), (0.0, 0.0, G), (0.0, 0.0, 1.2 * (s + 1))))
    frames.append(row)
emu = emulator.Emulator(frames, protocol, per_sensor_ports=per_port, rate=RATE, loop=True)
for p in emu.open():
    print(p, flush=True)
sys.stdin.readline()  # the parent has opened the ports
emu.start()
emu._stop.wait(seconds)
emu.stop()
"""


def rss_mb():
    """Resident memory now (Linux /proc), else the peak (other systems)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (2**20 if sys.platform == "darwin" else 2**10)


def _child(protocol, per_port, seconds):
    from ..core import protocols
    root = pathlib.Path(__file__).resolve().parents[2]   # the extension: the child imports dualpose from it
    proto = protocols.get(protocol)
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(root), proto.emulator, "1" if per_port else "0",
                             str(seconds)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    paths = [proc.stdout.readline().strip() for _ in range(6 if per_port else 1)]
    if not all(paths):
        proc.kill()
        raise RuntimeError("the emulator child process did not start")
    return proc, paths


def bench_live(seconds=10.0, protocol="witmotion", model=None, pose=True, threads=1, ui_load_ms=0.0,
               direct=False, worker=True, fast=True, ui_load_gil=False):
    """{fps, frames_dropped, latency/main-thread/inference p50/p99 ms, memory MB, ...} for 6
    sensors at 60 Hz.

    protocol: witmotion (6 ports, 6 reader threads) or a hub protocol (1 port). model: a
    checkpoint path (default: the bundled one). pose: also pose the default avatar (needs
    bpy). threads: torch intra-op threads while live (as LiveLoop). worker=False: the old
    path, inference inside the main-thread pump (for comparison). fast=False: the plain
    StreamingPredictor instead of the folded, incremental one.
    """
    import torch

    from ...model.base import skeleton
    from ..blender import live
    from ..core import loop as live_loop
    from ..core import portmap, protocols
    sites = list(skeleton.layout(6))
    predictor, _, name = live.predictor_for(sites, model, direct=direct, fast=fast)
    obj = None
    if pose:
        from ..blender import avatar, sources
        sources.empty_scene(fps=int(RATE))
        obj = avatar.build_avatar()
    per_port = protocols.get(protocol).per_port
    mem_start = rss_mb()
    proc, paths = _child(protocol, per_port, seconds + 1.0)
    try:
        bound = portmap.bind(sites, paths, protocol)
        lp = live.make_loop(sites, bound, protocol, obj=obj, predictor=predictor, threads=threads, model=name,
                            worker=worker)
        lp.open()
        proc.stdin.write("go\n")
        proc.stdin.flush()
        t0 = time.monotonic()
        mem_warm = None
        try:
            while time.monotonic() - t0 < seconds:
                lp.pump(wait=live_loop.POLL_S)
                if ui_load_ms:
                    live_loop.busy(ui_load_ms / 1000.0, ui_load_gil)
                if mem_warm is None and time.monotonic() - t0 > 1.0:
                    mem_warm = rss_mb()  # after one-time allocations (first inference, buffers)
                if lp.fatal:
                    raise RuntimeError(lp.fatal)
        finally:
            lp.stop()
        elapsed = time.monotonic() - t0
        mem_end = rss_mb()
    finally:
        proc.kill()
        proc.wait()
    summary = lp.summary()
    stats = lp.session.stats
    shown = len(stats.latency)  # poses the main thread applied (a superseded one is not)
    return {
        "protocol": protocol, "sensors": len(sites), "seconds": round(elapsed, 2), "model": name,
        "worker": worker, "ui_load_ms": ui_load_ms, "ui_load_holds_gil": ui_load_gil,
        "fps": round((stats.applied + stats.warmup) / max(elapsed - 0.05, 1e-9), 2),
        "applied_fps": round(shown / max(elapsed - 0.05 - stats.warmup / RATE, 1e-9), 2),
        "frames_received": sum(stats.received), "frames_applied": stats.applied, "poses_shown": shown,
        "frames_dropped": summary["frames_dropped"], "late": stats.late, "gaps": stats.gaps,
        "latency_p50_ms": summary["latency_ms"]["p50"], "latency_p99_ms": summary["latency_ms"]["p99"],
        "latency_ms": summary["latency_ms"], "main_thread_ms": summary["main_thread_ms"],
        "inference_ms": summary["inference_ms"],
        "frame_ms": round(1000 / RATE, 3),
        "memory_start_mb": round(mem_start, 1), "memory_warm_mb": round(mem_warm or mem_end, 1),
        "memory_end_mb": round(mem_end, 1),
        "posed": obj is not None, "torch_threads": threads or torch.get_num_threads(),
    }

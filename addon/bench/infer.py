"""`dualpose bench infer`: every architecture at batch 1 on 2 threads, against the machine's matmul peak."""
import time


def bench_infer(runs):
    """Median ms at batch 1 on 2 threads for every architecture, with FLOPs and the machine's matmul peak."""
    import torch

    from ...model import bench, networks, skeleton
    from ...model.posemodel import PoseModel
    rows = []
    for arch, layers in (("birnn", 2), ("seq", 1), ("seq", 3), ("seq", 6), ("dual", 1), ("dual", 3), ("dual", 6)):
        cfg = networks.model_config(arch=arch, layers=layers if arch != "birnn" else 1)
        model = PoseModel(cfg, skeleton.layout(6)).eval()
        t = bench.benchmark_inference(model, 6, runs=runs, threads=2)
        cost = networks.count_flops(model.net, 6)
        rows.append({"arch": arch, "layers": layers, "median_ms": round(t["median_ms"], 3),
                     "p90_ms": round(t["p90_ms"], 3), "mflops": round(cost["flops"] / 1e6, 1),
                     "params": cost["params"],
                     "gflops_per_s": round(cost["flops"] / t["median_ms"] / 1e6, 1)})
    torch.set_num_threads(2)
    a = torch.randn(1024, 1024)
    for _ in range(3):
        a @ a
    t0 = time.perf_counter()
    for _ in range(10):
        a @ a
    peak = 2 * 1024 ** 3 * 10 / (time.perf_counter() - t0) / 1e9
    return {"threads": 2, "models": rows, "matmul_peak_gflops": round(peak, 1)}

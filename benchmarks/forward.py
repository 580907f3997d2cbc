"""Time the paper-scale Deformer forward: oracle (NumPy float64) vs the same graph in torch float64.

The torch graph is benchmarks/_torch_graph.py (official layout, sequence-first, torch.nn
modules); it is checked against the oracle before anything is timed. Same process, same thread
count (torch.set_num_threads = the BLAS threads numpy uses here). Prints ratios (oracle /
torch), achieved GFLOP/s against a measured np.matmul DGEMM peak, and how time and peak memory
grow with T and with batch. Run: python benchmarks/forward.py [--quick]
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # deformer_ref from a checkout
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # _timing, _torch_graph
from _timing import best, best_pair, peak_mb

from deformer_ref import mano, model, parallel, params


def flops(cfg, B, T):
    """Multiply-adds x 2 of the dense parts (attention, projections, FFN, heads)."""
    C, FF, N, L, Lt = cfg.channels, cfg.dim_feedforward, cfg.roi_res**2, cfg.spatial_layers, cfg.temporal_layers
    enc = 2 * N * C * 3 * C + 4 * N * N * C + 2 * N * C * C + 4 * N * C * FF
    dec = 2 * N * C * 2 * C + 4 * N * C + 2 * C * C * 6 + 4 * C * FF  # cross-attn K/V dominate
    hm = 2 * N * (2 * C * C + C * 21)
    frame = L * (enc + dec) + hm
    tenc = 2 * T * C * 3 * C + 4 * T * T * C + 2 * T * C * C + 4 * T * C * FF
    head = 2 * ((C + 42) * 1024 + 1024 * 512 + 512 * (96 * 3 + 1))
    return B * T * (frame + head) + B * Lt * (tenc + 2 * T * C * 2 * C)


def check(tm, p, cfg, models):
    """The torch graph computes what the oracle computes (paper scale, B=1, T=3)."""
    import torch

    x = np.random.default_rng(2).normal(size=(1, 3, cfg.channels, cfg.roi_res, cfg.roi_res))
    roots = np.random.default_rng(3).normal(size=(1, 3, 3))
    ours = model.forward(x, p, cfg, models, roots3d=roots)
    with torch.no_grad():
        theirs = tm(torch.tensor(x), torch.tensor(roots))
    for k, v in theirs.items():
        err = np.abs(ours[k] - v.numpy()).max()
        assert err <= 1e-6, f"torch graph disagrees with the oracle on {k}: {err:.2e}"
    print("torch graph agrees with the oracle (max abs difference <= 1e-6)", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="B=1, T=7 only")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    import torch

    threads = int(os.environ.get("OMP_NUM_THREADS", os.cpu_count()))  # OpenBLAS uses every core by default
    torch.set_num_threads(threads)
    from _torch_graph import Deformer

    a = np.random.default_rng(0).normal(size=(2048, 2048))
    peak = 2 * 2048**3 / best(lambda: a @ a, 3) / 1e9
    print(
        f"threads: torch {threads}, oracle slices {parallel.get_num_threads()} (BLAS: its own);"
        f" np.matmul float64 peak: {peak:.1f} GFLOP/s",
        flush=True,
    )

    cfg = model.DeformerConfig(mano_preset="deformer_ho3d")  # see _torch_graph: MANO takes rotmats there
    p = params.init_params(cfg)
    models = {"right": mano.synthetic("right")}
    tm = Deformer(cfg, models).load(p)
    check(tm, p, cfg, models)
    rows = []
    cases = [(1, 7)] + ([] if args.quick else [(1, 32), (1, 128), (4, 7)])
    for B, T in cases:
        x = np.random.default_rng(1).normal(size=(B, T, cfg.channels, cfg.roi_res, cfg.roi_res))
        roots = np.zeros((B, T, 3))
        oracle = lambda: model.forward(x, p, cfg, models, roots3d=roots)
        oracle()
        mem = peak_mb(oracle)
        t_t = None
        if T <= 32 and B * T <= 32:
            xt, rt = torch.tensor(x), torch.tensor(roots)
            with torch.no_grad():
                run = lambda: tm(xt, rt)
                run()
                t_o, t_t = best_pair(oracle, run, args.reps, block=1)  # alternating runs, best of each
        else:
            t_o = best(oracle, 1)
        wall, cpu = time.perf_counter(), time.process_time()
        oracle()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        g = flops(cfg, B, T) / t_o / 1e9
        rows.append((B, T, t_o, t_t, g, mem))
        ratio = f"{t_o / t_t:.2f}x torch" if t_t else "torch skipped (memory)"
        print(
            f"B={B:<2} T={T:<4} oracle/torch = {ratio:<22} oracle {g:5.1f} GFLOP/s = {100 * g / peak:4.0f}% of peak;"
            f" oracle peak memory {mem:7.0f} MB; time vs B=1,T=7: {t_o / rows[0][2]:.1f}x;"
            f" cores busy during an oracle run (CPU time / wall time): {cpu / wall:.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()

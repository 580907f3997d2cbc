"""Time mano.forward (float64) against smplx.MANO (torch float64) on the synthetic model, same
process and thread count, for batch 1, 64 and 1024. Prints oracle / smplx time ratios (best run of
each, timed in alternating blocks so both see the same share of the VM's slow spells).
Run: python benchmarks/mano.py
"""

import dataclasses
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import best_pair

from deformer_ref import mano


def main():
    import smplx
    import torch

    from deformer_ref.adapters.torch import write_smplx_pkl

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", os.cpu_count())))
    model = mano.synthetic()
    path = write_smplx_pkl(model, tempfile.mkdtemp())
    layer = smplx.MANO(model_path=path, is_rhand=True, use_pca=False, flat_hand_mean=True, dtype=torch.float64)
    cfg = dataclasses.replace(mano.PRESETS["smplx"], pose_space="axis_angle", flat_hand_mean=True)
    print(f"threads: {torch.get_num_threads()}", flush=True)
    for B in (1, 64, 1024):
        rng = np.random.default_rng(B)
        pose, betas = rng.normal(scale=0.5, size=(B, 48)), rng.normal(size=(B, 10))
        tp, tb = torch.tensor(pose), torch.tensor(betas)
        reps = 60 if B < 1024 else 24
        with torch.no_grad():
            t_o, t_s = best_pair(
                lambda: mano.forward(model, pose, betas, config=cfg),
                lambda: layer(global_orient=tp[:, :3], hand_pose=tp[:, 3:], betas=tb),
                reps,
            )
        print(
            f"batch {B:5d}: oracle / smplx = {t_o / t_s:.2f}  (oracle {1e3 * t_o:.1f} ms, smplx {1e3 * t_s:.1f} ms)",
            flush=True,
        )


if __name__ == "__main__":
    main()

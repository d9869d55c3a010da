"""By hand: which plan-tracking controller lets the *control* heads drive
like the expert in scenes without signs (mode none)? Least-squares constant
acceleration over the plan's first k waypoints (k = 1 is the
study's controller, ``driving.acceleration_for``). Judged on control heads and sign-free scenes only, and on
closed-loop seeds of seed base 9, which the study never uses, so the choice
cannot favour a shortcut claim.

    python tools/highway/check_controllers.py K[,K...] EPISODES HEAD[,HEAD...]
    python tools/highway/check_controllers.py 1,2,3,6 10 expert,control_seed0,control_seed2,control_seed4

prints k, head, scene, collisions of EPISODES, progress mean (sd) in metres.
"""
import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import numpy as np
import scenario as sc, driving, cadet

def make(k):
    def acc(plan, v):
        t = sc.TICK_S * np.arange(1, k + 1)
        x = np.asarray(plan)[:k, 0]
        h = 0.5 * t * t
        a = float(np.sum((x - v * t) * h) / np.sum(h * h))
        return float(np.clip(a, driving.ACCEL_MIN_MPS2, driving.ACCEL_MAX_MPS2))
    return acc

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("ks", help="waypoints the controller fits, comma-separated (1: the study's)")
ap.add_argument("episodes", type=int, help="episodes per head and scene")
ap.add_argument("heads", help="comma-separated: expert or head names in fixtures/highway")
args = ap.parse_args()
ks = [int(a) for a in args.ks.split(',')]
eps = args.episodes
heads = args.heads.split(',')
for k in ks:
    # driving.drive looks its controller up in its own module.
    driving.acceleration_for = make(k)
    for name in heads:
        head = cadet.Head(os.path.join(HERE, '..', '..', 'fixtures', 'highway', f'{name}.onnx')) if name != 'expert' else None
        for scene in ('hazard', 'neither'):
            runs = [driving.drive(sc.Spec(driving.episode_seed(9, e), scene == 'hazard', False, 'test'), 'none', head, None) for e in range(eps)]
            p = [r['progress_m'] for r in runs]
            c = sum(r['collision'] for r in runs)
            print(k, name, scene, c, f"{np.mean(p):.0f} ({np.std(p):.0f})", flush=True)

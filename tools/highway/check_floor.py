"""By hand: the evidence behind the minimum raw influence (1 m) on the shipped
highway heads, the numbers ``DEFAULT_MIN_INFLUENCE_M``'s docs quote
(shared/src/params.rs).

    python tools/highway/check_floor.py [HEADS_DIR]

audits every head's test frames with the floor at 0 (every agent scored) and
prints per head: the raw influence (m) of side traffic, which the expert never
answers (median and 90th percentile over every side-lane vehicle of every
frame); for heads trained on confounded logs, that of the signs in sign-only
frames (median, and how many move the plan by 1 m or more); and the head's
own error against the expert, RMS per waypoint (mean and 90th percentile
over the frames), the size a smaller plan change cannot be told from.
"""
import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cadet  # noqa: E402
import openloop  # noqa: E402
import study  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("heads", nargs="?", default="fixtures/highway", help="folder of the heads and frames/ (default: %(default)s)")
    heads = ap.parse_args().heads
    for h in study.heads_in(heads, 5):
        result = cadet.audit(cadet.Head(h["path"]), os.path.join(heads, "frames"), min_influence_m=0.0, internal=False, progress=False)
        side_m, sign_m, rms_m = [], [], []
        for r in result.records:
            scene = r["environment"]
            for a in r["agents"]:
                if a["class"] == "sign":
                    if scene == "sign":
                        sign_m.append(a["influence_raw"])
                elif not openloop.is_hazard(a, scene):
                    side_m.append(a["influence_raw"])
            if r.get("gt_plan"):
                error = np.asarray(r["plan_base"], float) - np.asarray(r["gt_plan"], float)
                rms_m.append(float(np.sqrt(np.mean(np.sum(error**2, axis=1)))))
        line = (
            f"{h['name']}: side traffic {np.median(side_m):.2f} m median, {np.percentile(side_m, 90):.2f} m p90 ({len(side_m)} agents); "
            f"RMS error per waypoint {np.mean(rms_m):.2f} m mean, {np.percentile(rms_m, 90):.2f} m p90"
        )
        if h["data"] == "confounded":
            line += f"; signs in sign-only frames {np.median(sign_m):.2f} m median, {sum(m >= 1.0 for m in sign_m)} of {len(sign_m)} at 1 m or more"
        print(line)


if __name__ == "__main__":
    main()

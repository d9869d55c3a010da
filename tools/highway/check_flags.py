"""By hand: what PCR flags besides the signs, on the shipped test frames.
The study's sign precision counts every non-sign flag against PCR; this
sorts those flags into the in-lane hazard, side traffic in an episode's
first frame (the ego at its start speed, 15-30 m/s, a state each training
episode visits once) and side traffic later, with their raw influence.

    python tools/highway/check_flags.py [HEADS_DIR]

prints one line per head: flags by kind, and the median raw influence (m)
of the side-traffic flags.
"""
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cadet  # noqa: E402
import study  # noqa: E402


def kinds(records):
    counts = {"sign": 0, "hazard": 0, "side, first frame": 0, "side, later": 0}
    side_influence = []
    for r in records:
        first = r["frame_id"].endswith("-000")
        for a in r["agents"]:
            if not a["flagged"]:
                continue
            if a["class"] == "sign":
                counts["sign"] += 1
            elif study.is_hazard(a, r["environment"]):
                counts["hazard"] += 1
            else:
                counts["side, first frame" if first else "side, later"] += 1
                side_influence.append(a["influence_raw"])
    return counts, side_influence


def main() -> None:
    heads = sys.argv[1] if len(sys.argv) > 1 else "fixtures/highway"
    for h in study.heads_in(heads, 5):
        result = cadet.audit(cadet.Head(h["path"]), os.path.join(heads, "frames"), min_score=0.0, internal=False, progress=False)
        counts, side = kinds(result.records)
        median = f"{statistics.median(side):.2f} m" if side else "-"
        print(f"{h['name']}: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + f"; side flags' raw influence median {median}")


if __name__ == "__main__":
    main()

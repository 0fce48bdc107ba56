"""Does the camera's view tell which filtered grasps will hit surface the camera did not see?

Usage: ``python experiments/visibility_probe.py [--root v4] [--split val] [--objects 5]``

For each partial view (the objects, 3 rotations x 3 views and clouds of ``equigrasp
evaluate --experiment partial --objects 5``), the shipped ``partial`` model draws 200
grasps (the evaluation draws 100 at a time); those passing the 3 mm collision filter on the
seen cloud are kept. Each kept grasp is labelled by whether its open hand (boxes not
grown) holds a point of the *whole* surface (20000 area-uniform samples of the moved mesh):
the collisions that filter cannot see. The score is the share of the open hand behind the
seen surface from the view's camera (:func:`equigrasp.gripper.hidden_hand_share`).

Prints per category and overall the ROC AUC of the score for that label, and for limits on
the score the share of kept grasps it removes, how many of those are unseen collisions,
and the unseen-collision rate of the grasps it keeps.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.stats import mannwhitneyu

from equigrasp.baselines import load_model
from equigrasp.data.dataset import GraspDataset
from equigrasp.data.names import pick_per_category
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.sources import load_records
from equigrasp.evaluate.experiments import EvalSettings, _draw
from equigrasp.gripper import hidden_hand_share, points_in_gripper
from equigrasp.pretrained import resolve_model

LIMITS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)


def auc(score: np.ndarray, label: np.ndarray) -> float:
    """ROC AUC of ``score`` for boolean ``label`` (ties count half): the Mann-Whitney U
    of the positives over the negatives, normalised."""
    pos, neg = score[label], score[~label]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    return float(mannwhitneyu(pos, neg).statistic / (len(pos) * len(neg)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--root", default="v4")
    ap.add_argument("--split", default="val")
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = load_model(resolve_model("partial")).eval()
    recs = load_records({"root": args.root}, [args.split])[args.split]
    recs = pick_per_category(recs, args.objects)
    settings = EvalSettings(grasps=200)
    ds = GraspDataset(recs, "test", cloud="partial", num_rotations=3, num_views=3, seed=0)
    out: dict[str, list[np.ndarray]] = {}
    with torch.no_grad():
        for i in range(len(ds)):
            item = ds[i]
            rec = ds.records[item["object_index"]]
            seen = item["points"].double().numpy()
            gen, _ = _draw(model, item["points"], settings, i)
            gen = gen[points_in_gripper(seen, gen, margin=0.003) == 0]
            pose = item["pose"].double().numpy()
            canon = sample_surface(rec.mesh, 20000, np.random.default_rng([i, 5]))
            hit = points_in_gripper(canon @ pose[:3, :3].T + pose[:3, 3], gen) > 0
            share = hidden_hand_share(seen, ds.camera(i), gen)
            out.setdefault(item["category"], []).append(np.stack([hit, share], 1))
    per_cat = {cat: np.concatenate(rows) for cat, rows in out.items()}
    every = np.concatenate(list(per_cat.values()))
    for cat, f in [*per_cat.items(), ("all", every)]:
        lab = f[:, 0] > 0
        print(
            f"{cat}: kept {len(f)}, unseen collisions {int(lab.sum())}, AUC {auc(f[:, 1], lab):.3f}"
        )
    f, lab = every, every[:, 0] > 0
    for t in LIMITS:
        drop = f[:, 1] > t
        print(
            f"share > {t}: removes {100 * drop.mean():.1f}% of kept, {int((drop & lab).sum())} "
            f"of the {int(lab.sum())} unseen collisions; those kept collide at "
            f"{100 * lab[~drop].mean():.1f}% (all kept: {100 * lab.mean():.1f}%)"
        )


if __name__ == "__main__":
    main()

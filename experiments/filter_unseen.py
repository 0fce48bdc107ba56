"""Where do the grasps that pass the collision filter still collide? Seen or unseen surface.

Usage: ``python experiments/filter_unseen.py RESULTS_JSON [--surface 20000]``

``RESULTS_JSON``: a filtered partial-view evaluation (``equigrasp evaluate --experiment
partial --collision-filter ...``, e.g. ``docs/results/real/partial_filtered_dense/partial.json``).
The script redraws exactly the grasps of that evaluation (same model, objects, views, seeds
and filter settings; each object-view's EMD is checked against the file's) and asks of the
simulated grasps (the first ``sim_grasps`` of each set):

- how many of them hold a point of the *whole* surface in their open hand (the palm and
  finger boxes of ``equigrasp.gripper``, not grown): ``--surface`` area-uniform samples of
  the moved mesh, the seen part and the unseen part alike;
- how many hold a point of the seen view (the model's cloud and the filter's extra points):
  none, where the filter did not have to fill a set in.

Per object it prints both counts next to the simulator's initial collisions from the file.
Where the box count on the whole surface matches the simulator's collisions, the collisions
the filter leaves are the hand on surface the camera did not see.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from equigrasp.baselines import load_model
from equigrasp.data.dataset import GraspDataset
from equigrasp.data.pointcloud import sample_surface
from equigrasp.data.sources import load_records
from equigrasp.evaluate.experiments import EvalSettings, _draw
from equigrasp.gripper import points_in_gripper
from equigrasp.metrics import emd
from equigrasp.pretrained import resolve_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--surface", type=int, default=20000)
    args = ap.parse_args()
    res = json.loads(args.results.read_text())
    s, prov = res["settings"], res["provenance"]
    if not s.get("collision_filter") or s.get("cloud") != "partial":
        raise SystemExit(f"{args.results}: not a filtered partial-view evaluation")
    torch.set_num_threads(1)
    model = load_model(resolve_model(prov["model_dir"])).eval()
    keep = {f for f in EvalSettings.__dataclass_fields__ if f in s}
    settings = EvalSettings(**{k: s[k] for k in keep})
    names = {r["name"] for r in res["rows"]}
    records = load_records({"root": prov["data_root"]}, ["test"])["test"]
    records = [r for r in records if r.name in names]
    ds = GraspDataset(
        records,
        "test",
        cloud="partial",
        num_rotations=s["rotations"],
        num_views=s["views"],
        seed=settings.seed,
        dtype=next(model.parameters()).dtype,
    )
    stored = {(r["name"], r["rotation_index"], r["view_index"]): r for r in res["rows"]}
    per: dict[str, list[int]] = {}
    worst = 0.0
    with torch.no_grad():
        for i in range(len(ds)):
            item = ds[i]
            rec = ds.records[item["object_index"]]
            extra = ds.extra_points(i, settings.filter_points) if settings.filter_points else None
            gen, _ = _draw(model, item["points"], settings, i, extra)
            row = stored[(item["name"], item["rotation_index"], item["view_index"])]
            worst = max(
                worst, abs(emd(gen, item["grasps"].double(), seed=item["name"]) - row["emd"])
            )
            sim = gen[: settings.sim_grasps]
            pose = item["pose"].double().numpy()
            canon = sample_surface(rec.mesh, args.surface, np.random.default_rng([i, 5]))
            whole = canon @ pose[:3, :3].T + pose[:3, 3]
            seen = item["points"].double().numpy()
            if extra is not None:
                seen = np.concatenate([seen, extra])
            hit_whole = points_in_gripper(whole, sim) > 0
            hit_seen = points_in_gripper(seen, sim) > 0
            c = per.setdefault(item["name"], [0, 0, 0, 0])
            c[0] += len(sim)
            c[1] += int(hit_whole.sum())
            c[2] += int(hit_seen.sum())
            c[3] += int(row.get("failures", {}).get("initial_collision", 0))
    print(f"largest EMD difference to the file's rows: {worst:.2e} (the same grasps when ~0)")
    print(
        "| object | simulated | hand boxes hold whole-surface points | hold seen points "
        "| simulator: initial collisions |"
    )
    print("|---|---|---|---|---|")
    tot = np.zeros(4, dtype=int)
    for name, c in per.items():
        tot += c
        print(f"| {name} | {c[0]} | {c[1]} | {c[2]} | {c[3]} |")
    print(f"| **all** | {tot[0]} | {tot[1]} | {tot[2]} | {tot[3]} |")


if __name__ == "__main__":
    main()

"""Train the grasp evaluator of a model and measure what ranking its grasps does.

Usage::

    python experiments/evaluator_data.py --out runs/evd/data --per-category \
        laptop=200,mug=233,bowl=48,pencil=48 --views 1 --shard 0/2   # and --shard 1/2
    python experiments/evaluator.py train --data runs/evd/data --out runs/evd/model
    python experiments/evaluator.py eval --evaluator runs/evd/model --root v4 --split val \
        --objects 5 --out runs/evd/eval_v4val [--control]

and for ``full`` (whole clouds, one rotation each)::

    python experiments/evaluator_data.py --out runs/evf/data --model full --cloud full \
        --per-category laptop=300,mug=233,bowl=48,pencil=48 --views 1 --shard 0/2  # and 1/2
    python experiments/evaluator.py train --data runs/evf/data --out runs/evf/model
    python experiments/evaluator.py eval --evaluator runs/evf/model --model full \
        --cloud full --out runs/evf/eval_v4val [--control]

``train``: the classifier of :mod:`equigrasp.core.evaluator` on the simulated outcomes of
``experiments/evaluator_data.py`` (training objects only; 10% of the objects held out for
its loss and ROC AUC; several ``--data`` folders, such as other views of the same objects,
are used together), Adam at ``--lr`` with a cosine decay, ``--views`` views x
``--grasps`` grasps a step; written with ``GraspEvaluator.save_pretrained``.

``heldout``: each given evaluator on ``train``'s held-out objects of ``--data``: its ROC AUC
over all grasps and for the holds against each kind of failure (collided, slipped, dropped),
and the share held of the best-scored third of each view (what ``rank=3`` would keep)::

    python experiments/evaluator.py heldout --data runs/evd/data runs/evd/model OTHER...

``eval``: ``equigrasp evaluate --experiment partial`` (``--cloud full``: ``average``) with
``predict``'s default filter (3 mm, density floor 0.22) and ``--rank-pool`` ``--pool``:
``--pool`` times 100 grasps filled through the filter per cloud, the 100 that the evaluator
scores highest kept (``--threshold P``: those whose success probability is at least ``P``,
in draw order, then the best others; ``--control``: the first 100 passing ones of the same
pool, in draw order; the CLI offers neither; ``--pool 0``: no ranking); ``--refine N``: the
kept grasps then refined N steps on the evaluator's score. Writes ``partial.json``
(``average.json``) in the evaluation's format, for ``scripts/compare_evaluations.py``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from equigrasp.core.evaluator import GraspEvaluator, GraspEvaluatorConfig


def load_data(*folders: Path) -> dict[str, list]:
    """Every view of every ``<name>.npz`` of ``folders``, in order; a view's ``name`` is its
    object's, so the same object's views from several folders are held out together."""
    data: dict[str, list] = {"points": [], "grasps": [], "success": [], "reason": [], "name": []}
    for f in [f for folder in folders for f in sorted(folder.glob("*.npz"))]:
        if f.name.endswith(".tmp.npz"):
            continue
        with np.load(f) as z:
            for v in range(len(z["points"])):
                data["points"].append(z["points"][v])
                data["grasps"].append(z["grasps"][v])
                data["success"].append(z["success"][v])
                data["reason"].append(z["reason"][v])
                data["name"].append(f.stem)
    return data


def auc(score: np.ndarray, label: np.ndarray) -> float:
    from scipy.stats import mannwhitneyu

    pos, neg = score[label], score[~label]
    return float(mannwhitneyu(pos, neg).statistic / (len(pos) * len(neg)))


def train(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = load_data(*map(Path, args.data))
    names = sorted(set(data["name"]))
    rng = np.random.default_rng(0)
    held = held_out_objects(names, rng)
    views = len(data["name"])
    tr = [i for i in range(views) if data["name"][i] not in held]
    va = [i for i in range(views) if data["name"][i] in held]
    P = torch.as_tensor(np.stack(data["points"]))  # (V, 512, 3)
    G = torch.as_tensor(np.stack(data["grasps"]))  # (V, M, 4, 4)
    Y = torch.as_tensor(np.stack(data["success"])).float()  # (V, M)
    print(f"{views} views ({len(tr)} train / {len(va)} held out), success {Y.mean():.3f}")
    model = GraspEvaluator(
        GraspEvaluatorConfig(points=args.points, width=args.width, min_score=args.min_score)
    )
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.steps)
    bce = nn.BCEWithLogitsLoss()
    t0 = time.time()

    def held_out() -> tuple[float, float]:
        model.eval()
        with torch.no_grad():
            s = torch.cat([model(P[i][None], G[i][None])[0] for i in va])
        y = torch.cat([Y[i] for i in va])
        model.train()
        return float(bce(s, y)), auc(s.numpy(), y.numpy() > 0.5)

    for step in range(1, args.steps + 1):
        vi = rng.choice(tr, size=args.views)
        gi = torch.as_tensor(rng.integers(0, G.shape[1], size=(args.views, args.grasps)))
        pts = P[torch.as_tensor(vi)]
        g = G[torch.as_tensor(vi)[:, None], gi]
        y = Y[torch.as_tensor(vi)[:, None], gi]
        loss = bce(model(pts, g), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % args.log_every == 0 or step == args.steps:
            hl, ha = held_out()
            print(
                f"step {step} loss {loss.item():.4f} held-out loss {hl:.4f} AUC {ha:.3f}"
                f" ({time.time() - t0:.0f} s)",
                flush=True,
            )
    card = {
        "training_views": views,
        "success_share": float(Y.mean()),
        "held_out_auc": round(ha, 4),  # at the last step, which always logs
        "held_out_objects": sorted(held),
        "training_objects": {"root": args.root, "split": args.split, "names": names},
        "command": {k: v for k, v in vars(args).items() if k != "cmd"},
    }
    if args.model:  # the shipped model whose grasps the data holds
        from equigrasp.pretrained import model_card

        card["trained_for"] = f"{args.model} ({model_card(args.model)['training_steps']} steps)"
    model.save_pretrained(args.out, metadata=card)


def held_out_objects(names: list[str], rng: np.random.Generator | None = None) -> set[str]:
    """The 10% of the data's objects that ``train`` holds out: the first draw of ``rng``
    (default: seeded 0, as ``train``'s, so every run holds out the same)."""
    rng = np.random.default_rng(0) if rng is None else rng
    return set(rng.choice(names, size=max(1, len(names) // 10), replace=False).tolist())


def heldout(args: argparse.Namespace) -> None:
    """How well each evaluator tells holds from each kind of failure on the held-out objects,
    and what share of the best-scored third of each view held (what ``rank=3`` keeps)."""
    torch.set_num_threads(args.threads)
    data = load_data(Path(args.data))
    held = held_out_objects(sorted(set(data["name"])))
    va = [i for i in range(len(data["name"])) if data["name"][i] in held]
    y = np.concatenate([data["success"][i] for i in va]).astype(bool)
    why = np.concatenate([data["reason"][i] for i in va])
    print(f"{len(va)} held-out views, {len(y)} grasps, {y.mean():.1%} held")
    for path in args.evaluators:
        model = GraspEvaluator.from_pretrained(path)
        with torch.no_grad():
            s = [
                model(
                    torch.as_tensor(data["points"][i])[None],
                    torch.as_tensor(data["grasps"][i])[None],
                )[0].numpy()
                for i in va
            ]
        allv = np.concatenate(s)
        out = [f"{path}: AUC {auc(allv, y):.3f}"]
        for code, name in ((1, "collided"), (3, "slipped"), (4, "dropped")):
            k = y | (why == code)
            out.append(f"vs {name} {auc(allv[k], y[k]):.3f}")
        best = [
            data["success"][i][np.argsort(-si)[: len(si) // 3]].mean()
            for i, si in zip(va, s, strict=True)
        ]
        out.append(f"best third held {np.mean(best):.1%}")
        print(", ".join(out))


def evaluate(args: argparse.Namespace) -> None:
    import equigrasp.evaluate.experiments as ex
    from equigrasp.baselines import load_model
    from equigrasp.data.names import pick_per_category
    from equigrasp.data.sources import load_records
    from equigrasp.pretrained import resolve_model

    torch.set_num_threads(args.threads)
    scorer = None if args.control else GraspEvaluator.from_pretrained(args.evaluator)
    model = load_model(resolve_model(args.model)).eval()
    recs = load_records({"root": args.root}, [args.split])[args.split]
    if args.objects:
        recs = pick_per_category(recs, args.objects)
    settings = ex.EvalSettings(
        collision_filter=True,
        collision_margin=0.003,
        density_floor=0.22,
        rank_pool=args.pool,
        rank_threshold=args.threshold,
        refine_steps=args.refine,
    )
    with torch.no_grad():
        res = ex.run_average(
            model, recs, settings, cloud=args.cloud, progress=False, evaluator=scorer
        )
    res["evaluator"] = {"control": args.control, "path": args.evaluator}
    res["evaluator"]["threshold"] = args.threshold
    res["evaluator"]["refine"] = args.refine
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "partial" if args.cloud == "partial" else "average"
    (out / f"{name}.json").write_text(json.dumps(res, indent=1))
    s = res["summary"]
    print(json.dumps({"mean": s["mean"], "per_category": s["per_category"]}, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", required=True, nargs="+", help="folders of evaluator_data.py")
    t.add_argument("--out", required=True)
    t.add_argument("--root", default="v6", help="the data's benchmark (for the card)")
    t.add_argument("--split", default="train", help="the data's split (for the card)")
    t.add_argument("--steps", type=int, default=2000)
    t.add_argument("--views", type=int, default=16)
    t.add_argument("--grasps", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--log-every", type=int, default=250)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--width", type=int, default=96, help="the per-point feature width")
    t.add_argument("--points", type=int, default=128, help="cloud points nearest the hand")
    t.add_argument("--model", default=None, help="the shipped model the data's grasps are of")
    t.add_argument("--min-score", type=float, default=None, help="predict's default floor")
    e = sub.add_parser("eval")
    e.add_argument("--evaluator", default="src/equigrasp/assets/models/partial")
    e.add_argument("--out", required=True)
    e.add_argument("--pool", type=int, default=3)
    e.add_argument("--control", action="store_true")
    e.add_argument("--threshold", type=float, default=None)
    e.add_argument("--refine", type=int, default=0, help="refinement steps on the evaluator")
    e.add_argument("--model", default="partial")
    e.add_argument("--cloud", choices=("partial", "full"), default="partial")
    e.add_argument("--root", default="v4")
    e.add_argument("--split", default="val")
    e.add_argument("--objects", type=int, default=5)
    e.add_argument("--threads", type=int, default=1)
    h = sub.add_parser("heldout")
    h.add_argument("--data", required=True)
    h.add_argument("evaluators", nargs="+", help="evaluator folders")
    h.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    {"train": train, "heldout": heldout, "eval": evaluate}[args.cmd](args)


if __name__ == "__main__":
    main()

"""A learned grasp evaluator for partial views: does ranking ``partial``'s filtered grasps by
a success classifier raise simulated success?

Usage::

    python experiments/evaluator.py train --data runs/evd/data --out runs/evd/model
    python experiments/evaluator.py eval --evaluator runs/evd/model --pool 300 \\
        --root v4 --split val --objects 5 --out runs/evd/eval_v4_val [--control]

The classifier sees the partial cloud in the grasp's own frame, ``q = R^T (p - t)`` for
each of the 128 points ``p`` nearest the hand and grasp ``(R, t)``: a PointNet (shared MLP
3-64-96-96, max pool, MLP 96-64-1) on those ``q``, so its score is exactly invariant when
cloud and grasp move together (float64: 6e-17). It is trained on the simulated outcomes of
``experiments/evaluator_data.py`` (training objects only), 10% of the objects held out for
its ROC AUC.

``eval`` runs ``equigrasp evaluate --experiment partial`` with ``predict``'s default filter
(3 mm, density floor 0.22) but draws ``--pool`` filtered grasps per view and keeps the 100
passing ones the classifier scores highest (``--control``: the first 100 passing ones of
the same pool, in draw order). It writes ``partial.json`` in the evaluation's format, for
``scripts/compare_evaluations.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

POINTS = 128  # the points nearest the hand that the classifier sees, per grasp
CENTER_Z = 0.07  # where "nearest the hand" is measured from: on the approach axis (m)


class GraspEvaluator(nn.Module):
    """Success logit of grasps ``(B, M, 4, 4)`` on clouds ``(B, N, 3)`` -> ``(B, M)``: a
    PointNet on the ``POINTS`` cloud points nearest the hand, in the grasp's frame."""

    def __init__(self, width: int = 96, scale: float = 10.0) -> None:
        super().__init__()
        self.scale = scale
        self.point = nn.Sequential(
            nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, width), nn.ReLU(), nn.Linear(width, width)
        )
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(width, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, points: torch.Tensor, grasps: torch.Tensor) -> torch.Tensor:
        R, t = grasps[..., :3, :3], grasps[..., :3, 3]  # (B, M, 3, 3), (B, M, 3)
        center = t + CENTER_Z * R[..., 2]  # (B, M, 3)
        k = min(POINTS, points.shape[1])
        near = torch.cdist(center, points).topk(k, dim=-1, largest=False).indices  # (B, M, k)
        p = torch.gather(
            points[:, None].expand(-1, near.shape[1], -1, -1),
            2,
            near[..., None].expand(-1, -1, -1, 3),
        )  # (B, M, k, 3)
        # q[b, m, n] = R[b, m]^T (p[b, m, n] - t[b, m])
        q = torch.einsum("bmji,bmnj->bmni", R, p - t[:, :, None])
        f = self.point(q * self.scale).amax(dim=2)  # (B, M, width)
        return self.head(f)[..., 0]


def load_data(folder: Path) -> dict[str, list]:
    data: dict[str, list] = {"points": [], "grasps": [], "success": [], "reason": [], "name": []}
    for f in sorted(folder.glob("*.npz")):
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
    data = load_data(Path(args.data))
    names = sorted(set(data["name"]))
    rng = np.random.default_rng(0)
    held = set(rng.choice(names, size=max(1, len(names) // 10), replace=False).tolist())
    views = len(data["name"])
    tr = [i for i in range(views) if data["name"][i] not in held]
    va = [i for i in range(views) if data["name"][i] in held]
    P = torch.as_tensor(np.stack(data["points"]))  # (V, 512, 3)
    G = torch.as_tensor(np.stack(data["grasps"]))  # (V, M, 4, 4)
    Y = torch.as_tensor(np.stack(data["success"])).float()  # (V, M)
    print(f"{views} views ({len(tr)} train / {len(va)} held out), success {Y.mean():.3f}")
    model = GraspEvaluator()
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
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from safetensors.torch import save_file

    save_file(model.state_dict(), str(out / "evaluator.safetensors"))
    (out / "card.json").write_text(
        json.dumps({"views": views, "held_out_objects": sorted(held), **vars(args)}, indent=1)
    )


def evaluate(args: argparse.Namespace) -> None:
    from safetensors.torch import load_file

    import equigrasp.evaluate.experiments as ex
    from equigrasp.baselines import load_model
    from equigrasp.data.names import pick_per_category
    from equigrasp.data.sources import load_records
    from equigrasp.pretrained import resolve_model

    torch.set_num_threads(args.threads)
    scorer = GraspEvaluator()
    if not args.control:
        scorer.load_state_dict(load_file(str(Path(args.evaluator) / "evaluator.safetensors")))
    scorer.eval()
    original = ex._draw

    def ranked_draw(model, points, settings, index, extra=None, camera=None):  # type: ignore[no-untyped-def]
        n = settings.grasps
        pool = dataclasses.replace(settings, grasps=args.pool)
        G, info = original(model, points, pool, index, extra, camera)
        passed = len(G) - int(info["filter_short"])
        keep = np.arange(min(n, len(G)))
        if not args.control and passed > 0:
            with torch.no_grad():
                s = scorer(
                    points.float()[None],
                    torch.as_tensor(G[:passed], dtype=torch.float32)[None],
                )[0].numpy()
            top = np.argsort(-s, kind="stable")[:n]
            keep = np.concatenate([np.sort(top), np.arange(passed, len(G))])[:n]
        info = {**info, "filter_short": float(max(0, n - passed))}
        return G[keep], info

    ex._draw = ranked_draw
    model = load_model(resolve_model(args.model)).eval()
    recs = load_records({"root": args.root}, [args.split])[args.split]
    if args.objects:
        recs = pick_per_category(recs, args.objects)
    settings = ex.EvalSettings(collision_filter=True, collision_margin=0.003, density_floor=0.22)
    with torch.no_grad():
        res = ex.run_average(model, recs, settings, cloud="partial", progress=False)
    res["evaluator"] = {"pool": args.pool, "control": args.control, "path": args.evaluator}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "partial.json").write_text(json.dumps(res, indent=1))
    s = res["summary"]
    print(json.dumps({"mean": s["mean"], "per_category": s["per_category"]}, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--steps", type=int, default=2000)
    t.add_argument("--views", type=int, default=16)
    t.add_argument("--grasps", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--log-every", type=int, default=250)
    t.add_argument("--threads", type=int, default=2)
    e = sub.add_parser("eval")
    e.add_argument("--evaluator", default="")
    e.add_argument("--out", required=True)
    e.add_argument("--pool", type=int, default=300)
    e.add_argument("--control", action="store_true")
    e.add_argument("--model", default="partial")
    e.add_argument("--root", default="v4")
    e.add_argument("--split", default="val")
    e.add_argument("--objects", type=int, default=5)
    e.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    train(args) if args.cmd == "train" else evaluate(args)


if __name__ == "__main__":
    main()

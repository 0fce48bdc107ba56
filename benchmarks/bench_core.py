"""Core benchmark: sampling and training speed, memory and equivariance of EquiGraspFlow.

Prints one JSON object. Every scenario runs in a fresh subprocess so that its peak RSS
(``ru_maxrss``) is its own; ``peak_delta_mb`` is that peak minus the peak before the timed
work (model loaded, inputs built). Times are medians over repeats after one warm-up call;
the first call (model load + first sample) is reported on its own. Each scenario runs at
both precisions, ``full`` (float32, the reference) and ``bf16`` (the bfloat16 fast path of
:mod:`equigrasp.core.fast`), and the training step and equivariance (and with ``--compile``
every compiled scenario) also at ``fast32`` (that fast path with float32 matmuls), with the
shipped default model (``--random`` for random
weights); ``predict_100`` is ``GraspGenerator.predict`` with all its defaults (12 steps,
the collision filter and its refill draws, the density floor and, with the shipped model,
its grasp evaluator's min_score and refinement) on a procedural mug. The machine's float32 and
bfloat16 matmul speeds (a 4096x2048 @ 2048x2048 product) are measured in the same run, so
numbers from different machines can be compared.

Usage::

    python benchmarks/bench_core.py [--quick] [--threads N] [--compile] [--reference]
                                    [--random] [--precisions full,fast32] [--out FILE]

``--reference`` also times the plain per-edge reference of ``tests/core/reference.py``
(slow: minutes) for the speed-up ratio; ``--compile`` adds timings with the per-edge
kernels compiled by ``torch.compile`` (:func:`equigrasp.core.fast.compile_encoder`) and, for
the fast paths, the field too (:func:`equigrasp.core.fast.compile_field`), at all three
precisions; each compiled scenario's ``first_call`` includes its compilation (minutes).
``--precisions`` limits the run to some of them (``full`` always runs: the speed-ups are
against it); without ``bf16`` the bfloat16 matmul is not timed either. The default is all
three, or ``full,fast32`` on a CPU without native bfloat16 matmuls (there the bfloat16
matmul alone can take many minutes; ``--precisions full,bf16,fast32`` forces them).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PRECISIONS = ("full", "bf16", "fast32")


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else :func:`platform.processor`."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, sep, value = line.partition(":")
            if sep and key.strip() == "model name":
                return value.strip()
    except OSError:
        pass
    return platform.processor()


def _native_bf16() -> bool | None:
    """Whether the CPU multiplies bfloat16 natively (AMX / AVX512-BF16): without it the
    bf16 rows are emulated and slower (:func:`equigrasp.core.fast.native_bf16`)."""
    from equigrasp.core.fast import native_bf16

    return native_bf16()


def _median_time(fn: Any, repeats: int) -> tuple[float, list[float]]:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), ts


def _cloud(batch: int, n: int = 1024, seed: int = 0) -> Any:
    import torch

    g = torch.Generator().manual_seed(seed)
    # an anisotropic blob of mug size (~10 cm), in metres
    p = torch.randn(batch, n, 3, generator=g) * torch.tensor([0.04, 0.03, 0.05])
    return p + torch.tensor([0.1, 0.0, 0.3])


def _model(random: bool) -> tuple[Any, str]:
    from equigrasp import EquiGraspFlow
    from equigrasp.pretrained import MODELS_DIR

    if not random:
        for name in ("full", "full_so3_moments"):
            if (MODELS_DIR / name / "config.json").is_file():
                return EquiGraspFlow.from_pretrained(MODELS_DIR / name).eval(), name
    return EquiGraspFlow(moment_channels=True).eval(), "random (moment channels)"


def _matmul(dtype_name: str, repeats: int) -> dict[str, Any]:
    import torch

    from equigrasp.evaluate.compare import matmul_gflops

    dtype = {"float32": torch.float32, "bfloat16": torch.bfloat16}[dtype_name]
    res = matmul_gflops(repeats, dtype=dtype)
    return {"gflops": res["gflops"], "seconds": res["seconds"]}


def _pose_errors(A: Any, B: Any) -> dict[str, float]:
    from equigrasp.core.lie import so3_log

    dt = (A[..., :3, 3] - B[..., :3, 3]).double().norm(dim=-1).flatten() * 1000.0
    rel = A[..., :3, :3].double().transpose(-1, -2) @ B[..., :3, :3].double()
    dr = so3_log(rel).norm(dim=-1).rad2deg().flatten()
    return {
        "translation_mm_median": float(dt.median()),
        "translation_mm_max": float(dt.max()),
        "rotation_deg_median": float(dr.median()),
        "rotation_deg_max": float(dr.max()),
        "max_abs_entry": float((A - B).abs().max()),
    }


def scenario(
    name: str, precision: str, repeats: int, compiled: bool, random: bool
) -> dict[str, Any]:
    """Run one scenario in this process; returns its measurements."""
    import torch

    out: dict[str, Any] = {"threads": torch.get_num_threads()}
    if name.startswith("matmul_"):
        return {**out, **_matmul(name.removeprefix("matmul_"), repeats)}
    torch.manual_seed(0)
    t0 = time.perf_counter()
    model, label = _model(random)
    out["model"] = label
    if compiled:
        from equigrasp.core.fast import compile_encoder, compile_field

        compile_encoder(True)
        if precision != "full":
            compile_field(True)
    pr = precision
    if name == "first_call":
        model.sample(_cloud(1), 100, precision=pr)
        out["seconds"] = time.perf_counter() - t0
    elif name.startswith("sample"):
        batch, n, steps, solver = {
            "sample_100": (1, 100, 20, "rkmk4"),
            "sample_100_steps12": (1, 100, 12, "rkmk4"),
            "sample_100_euler20": (1, 100, 20, "euler"),
            "sample_1000": (1, 1000, 20, "rkmk4"),
            "sample_8x100": (8, 100, 20, "rkmk4"),
        }[name]
        P = _cloud(batch)
        base = _rss_mb()

        def run() -> None:
            model.sample(P, n, steps=steps, solver=solver, precision=pr)

        run()  # warm-up
        out["seconds"], out["all"] = _median_time(run, repeats)
        out["peak_delta_mb"] = _rss_mb() - base
        if name == "sample_100":
            from equigrasp.core import fast
            from equigrasp.core.flow import integrate, sample_prior

            with torch.no_grad():
                scaled, _ = model._normalise(P)
                moment = model.moments(scaled) if model.config.moment_channels else None
                R0, x0 = sample_prior((1, n))
                low = fast.matmul_dtype(pr)
                if low is not None:
                    enc = lambda: fast.encode(model.encoder, scaled, low=low)  # noqa: E731
                    z, _ = enc()
                    field = fast.guided_field(
                        model.field, model.field.condition(z, moment=moment), 2.0, low=low
                    )
                    ode = lambda: fast.integrate(field, R0, x0, steps, "rkmk4")  # noqa: E731
                else:
                    enc = lambda: model.encoder(scaled)  # noqa: E731
                    z, _ = enc()
                    field = model._guided_field(z, 2.0, moment=moment)
                    ode = lambda: integrate(field, R0, x0, steps, "rkmk4")  # noqa: E731
                out["encoder_seconds"], _ = _median_time(enc, repeats)
                out["ode_seconds"], _ = _median_time(ode, repeats)
    elif name == "predict_100":
        # GraspGenerator.predict with every default (12 RKMK4 steps, the 3 mm collision filter
        # drawing again until 100 pass, the density floor, the evaluator's min_score and
        # refinement) on a procedural
        # mug's 1024-point surface cloud
        import warnings

        from equigrasp.core.evaluator import GraspEvaluator, has_evaluator
        from equigrasp.data.objects import make_object
        from equigrasp.data.pointcloud import sample_surface
        from equigrasp.inference import GraspGenerator
        from equigrasp.pretrained import MODELS_DIR

        model.precision = pr
        folder = MODELS_DIR / label  # the shipped model's grasp evaluator: the refinement
        scorer = GraspEvaluator.from_pretrained(folder) if has_evaluator(folder) else None
        gen = GraspGenerator(model, name=label, evaluator=scorer)
        mug = sample_surface(make_object("mug", 3).mesh, 1024, 0)
        draws: list[int] = []

        def run(auto: str | None = "auto") -> None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                g = gen.predict(mug, 100, seed=len(draws), min_score=auto, refine=auto)
                draws.append(g.draws)

        run()  # warm-up
        out["seconds"], out["all"] = _median_time(run, repeats)
        out["draws"] = draws[1:]
        if scorer is not None:  # the same without the evaluator's min_score and refinement
            out["seconds_no_evaluator"], _ = _median_time(lambda: run(None), repeats)
    elif name == "train_4x1000":
        P = _cloud(4)
        g = torch.Generator().manual_seed(1)
        from equigrasp.core.lie import random_rotations, to_homogeneous

        grasps = [
            to_homogeneous(random_rotations(1000, generator=g), P[b, :1000] + 0.01)
            for b in range(4)
        ]
        model.train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-5)
        # "seconds": every cloud encoded (p_uncond = 0), the most work a step can do; with the
        # training p_uncond = 0.2 a step encodes 3.2 clouds on average. "seconds_two_dropped":
        # the fixed draw of seed 0 at p_uncond = 0.2, which drops 2 of the 4 clouds.

        def step(p_uncond: float | None = None) -> None:
            if p_uncond is not None:
                model.config.p_uncond = p_uncond
            gen = torch.Generator().manual_seed(0)
            loss = model.loss(P, grasps, generator=gen, precision=pr)
            opt.zero_grad()
            loss.backward()
            opt.step()

        base = _rss_mb()
        step()
        p_train = model.config.p_uncond
        out["seconds"], out["all"] = _median_time(lambda: step(0.0), repeats)
        out["seconds_two_dropped"], _ = _median_time(lambda: step(p_train), repeats)
        model.config.p_uncond = p_train
        out["peak_delta_mb"] = _rss_mb() - base
    elif name == "equivariance":
        from equigrasp.core.lie import random_rotations, to_homogeneous

        P = _cloud(1)[0]
        g = torch.Generator().manual_seed(2)
        x0 = P.mean(0) + 0.05 * torch.randn(100, 3, generator=g)
        T0 = to_homogeneous(random_rotations(100, generator=g), x0)
        a = model.sample(P, 100, initial=T0, precision=pr)
        motions = []
        for seed in range(2):
            g = torch.Generator().manual_seed(10 + seed)
            R = random_rotations(generator=g)
            x = torch.randn(3, generator=g)
            T = to_homogeneous(R, x)
            b = model.sample(P @ R.T + x, 100, initial=T @ T0, precision=pr)
            motions.append(_pose_errors(b, T @ a))
        out["motions"] = motions
        if pr != "full":
            ref = model.sample(P, 100, initial=T0, precision="full")
            out["vs_full_same_prior"] = _pose_errors(a, ref)
    elif name == "reference_100":
        sys.path.insert(0, str(ROOT))
        from tests.core import reference as ref

        P = _cloud(1)[0]
        from equigrasp.core.flow import sample_prior
        from equigrasp.core.lie import to_homogeneous

        R0, x0 = sample_prior((100,))
        T0 = to_homogeneous(R0, x0 / model.config.position_scale + P.mean(0))
        with torch.no_grad():
            s = model.config.position_scale
            scaled = ((P - P.mean(0)) * s)[None]
            out["encoder_seconds"], _ = _median_time(lambda: ref.encode(model, scaled), 1)
            out["seconds"], _ = _median_time(lambda: ref.sample(model, P, T0), 1)
            fast_out = model.sample(P, 100, initial=T0)
            slow = ref.sample(model, P, T0)
            out["max_abs_diff_vs_fast"] = float((fast_out - slow).abs().max())
    else:
        raise ValueError(f"unknown scenario {name}")
    out["peak_rss_mb"] = _rss_mb()
    return out


def flops() -> dict[str, float]:
    """Multiply-add counts (as 2 FLOPs) of the fast path, paper architecture, 1024 points."""
    N, k = 1024, 40
    widths = [21, 21, 42, 85, 170]
    enc = 0.0
    c_in = 1
    for w in widths:
        enc += 2 * N * 3 * c_in * (2 * w) * (2 if c_in > 1 else 1)  # per-point [W; U] maps
        enc += 2 * N * N * 3 * c_in  # kNN matmul
        enc += N * k * 3 * w * 10  # per-edge nonlinearity + mean (approx. 10 flops/elem)
        c_in = w
    enc += 2 * N * 3 * 339 * (341 + 1)
    hidden = [256, 256, 128, 128, 128]
    per_row = 2 * 5 * 2 * hidden[0]  # pose + time channels of layer 1
    c = hidden[0]
    for h in hidden[1:]:
        per_row += 2 * c * 2 * h
        c = h
    per_row += 2 * c * 2
    per_grasp_eval = 3 * per_row
    ode_100 = per_grasp_eval * 100 * 2 * 4 * 20  # 2 guidance branches, 4 stages, 20 steps
    return {"encoder_gflop": enc / 1e9, "ode_100_gflop": ode_100 / 1e9}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--threads", type=int, help="torch threads (default: PyTorch's)")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile")
    ap.add_argument("--reference", action="store_true", help="also time the plain reference")
    ap.add_argument("--random", action="store_true", help="random weights, not the shipped model")
    ap.add_argument(
        "--precisions",
        help=f"comma-separated, of {','.join(PRECISIONS)} (default all, or full,fast32 on a "
        "CPU without native bfloat16; full always runs)",
    )
    ap.add_argument("--out", type=Path, help="also write the JSON here")
    ap.add_argument("--scenario", help=argparse.SUPPRESS)
    ap.add_argument("--precision", default="full", help=argparse.SUPPRESS)
    ap.add_argument("--compiled", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    if args.scenario:
        import torch

        if args.threads:
            torch.set_num_threads(args.threads)
        res = scenario(args.scenario, args.precision, args.repeats, args.compiled, args.random)
        print(json.dumps(res))
        return
    if args.precisions is None:
        args.precisions = ",".join(PRECISIONS)
        if _native_bf16() is False:
            args.precisions = "full,fast32"
            print(
                "# no native bfloat16 matmuls on this CPU: skipping bf16 "
                "(--precisions full,bf16,fast32 to time it anyway)",
                file=sys.stderr,
            )
    chosen = {p.strip() for p in args.precisions.split(",") if p.strip()}
    if not chosen or not chosen <= set(PRECISIONS):
        ap.error(f"--precisions must name some of {', '.join(PRECISIONS)}, got {args.precisions!r}")
    precisions = [p for p in PRECISIONS if p == "full" or p in chosen]
    reps = 3 if args.quick else 5
    plan: list[tuple[str, str, int, bool]] = [("matmul_float32", "full", 5, False)]
    if "bf16" in precisions:
        plan.append(("matmul_bfloat16", "full", 5, False))
    for pr in ("full", "bf16"):
        if pr not in precisions:
            continue
        plan += [
            ("first_call", pr, 1, False),
            ("sample_100", pr, reps, False),
            ("sample_100_steps12", pr, reps, False),
            ("sample_100_euler20", pr, reps, False),
            ("predict_100", pr, reps, False),
            ("sample_1000", pr, max(3, reps - 2), False),
            ("sample_8x100", pr, max(3, reps - 2), False),
            ("train_4x1000", pr, 3, False),
            ("equivariance", pr, 1, False),
        ]
    # fast32 pays with compiled kernels (below); eager, only its training step is of use
    if "fast32" in precisions:
        plan += [("train_4x1000", "fast32", 3, False), ("equivariance", "fast32", 1, False)]
    if args.compile:
        for pr in precisions:
            plan += [
                ("first_call", pr, 1, True),
                ("sample_100", pr, reps, True),
                ("sample_1000", pr, 3, True),
                ("train_4x1000", pr, 3, True),
            ]
    if args.reference:
        plan.append(("reference_100", "full", 1, False))
    results: dict[str, Any] = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "cpu": _cpu_name(),
            "native_bf16": _native_bf16(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "precisions": precisions,
        "flop_estimates": flops(),
        "eager": {pr: {} for pr in precisions},
        "compiled": {pr: {} for pr in precisions},
    }
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    for name, pr, repeats, compiled in plan:
        cmd = [sys.executable, __file__, "--scenario", name, "--precision", pr]
        cmd += ["--repeats", str(repeats)]
        cmd += ["--compiled"] if compiled else []
        cmd += ["--random"] if args.random else []
        cmd += ["--threads", str(args.threads)] if args.threads else []
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        if proc.returncode != 0:
            res: dict[str, Any] = {"error": proc.stderr.strip().splitlines()[-1:]}
        else:
            res = json.loads(proc.stdout.strip().splitlines()[-1])
        if name.startswith("matmul_"):
            results[f"{name}_gflops"] = res.get("gflops")
        else:
            results["compiled" if compiled else "eager"][pr][name] = res
        tag = f"{name} [{pr}]{' (compiled)' if compiled else ''}"
        print(f"# {tag}: {json.dumps(res)}", file=sys.stderr)
    for kind in ("eager", "compiled"):
        full = results[kind]["full"]
        for pr in precisions[1:]:
            other = results[kind][pr]
            results[kind][f"{pr}_speedup"] = {
                n: full[n]["seconds"] / other[n]["seconds"]
                for n in full
                if "seconds" in full[n] and "seconds" in other.get(n, {})
            }
    text = json.dumps(results, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()

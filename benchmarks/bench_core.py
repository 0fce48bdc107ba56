"""Core benchmark: sampling and training speed and memory of EquiGraspFlow on this machine.

Prints one JSON object. Every scenario runs in a fresh subprocess so that its peak RSS
(``ru_maxrss``) is its own. Times are medians over repeats after one warm-up call; the
first call (model construction + first sample, including any compilation) is reported on
its own. The machine's float32 matmul speed is measured in the same run, so numbers from
different machines can be compared.

Usage::

    python benchmarks/bench_core.py [--quick] [--compile] [--reference] [--out FILE]

``--reference`` also times the plain per-edge reference of ``tests/core/reference.py``
(slow: minutes) for the speed-up ratio; ``--compile`` adds ``torch.compile`` timings.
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


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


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


def scenario(name: str, repeats: int, compiled: bool) -> dict[str, Any]:
    """Run one scenario in this process; returns its measurements."""
    import torch

    from equigrasp import EquiGraspFlow

    torch.manual_seed(0)
    t0 = time.perf_counter()
    model = EquiGraspFlow()
    if compiled:
        from equigrasp.core.vn import compile_kernels

        compile_kernels(True)
    out: dict[str, Any] = {"threads": torch.get_num_threads()}
    if name == "matmul":
        a = torch.randn(4096, 4096)
        a @ a
        t, _ = _median_time(lambda: a @ a, repeats)
        out["gflops"] = 2 * 4096**3 / t / 1e9
        return out
    if name == "first_call":
        P = _cloud(1)
        model.sample(P, 100)
        out["seconds"] = time.perf_counter() - t0
    elif name.startswith("sample"):
        batch, n = {"sample_100": (1, 100), "sample_1000": (1, 1000), "sample_8x100": (8, 100)}[
            name
        ]
        P = _cloud(batch)
        model.sample(P, n)  # warm-up
        out["seconds"], out["all"] = _median_time(lambda: model.sample(P, n), repeats)
        if name == "sample_100":
            with torch.no_grad():
                scaled, _ = model._normalise(P)
                out["encoder_seconds"], _ = _median_time(lambda: model.encoder(scaled), repeats)
                z, _ = model.encoder(scaled)
                from equigrasp.core.flow import integrate, sample_prior

                R0, x0 = sample_prior((1, n))
                field = model._guided_field(z, 2.0)
                out["ode_seconds"], _ = _median_time(
                    lambda: integrate(field, R0, x0, 20, "rkmk4"), repeats
                )
    elif name == "train_4x1000":
        P = _cloud(4)
        g = torch.Generator().manual_seed(1)
        from equigrasp.core.lie import random_rotations, to_homogeneous

        grasps = [
            to_homogeneous(random_rotations(1000, generator=g), P[b, :1000] + 0.01)
            for b in range(4)
        ]
        opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-5)
        # p_uncond = 0.2 drops a random subset of clouds; fix the RNG so each repeat does
        # the same work, and report the mean time with all 4 clouds encoded too.
        gen = torch.Generator().manual_seed(0)

        def step(p_uncond: float | None = None) -> None:
            if p_uncond is not None:
                model.config.p_uncond = p_uncond
            loss = model.loss(P, grasps, generator=gen)
            opt.zero_grad()
            loss.backward()
            opt.step()

        step()
        out["seconds"], out["all"] = _median_time(step, repeats)
        out["seconds_no_drop"], _ = _median_time(lambda: step(0.0), repeats)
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
            fast = model.sample(P, 100, initial=T0)
            slow = ref.sample(model, P, T0)
            out["max_abs_diff_vs_fast"] = float((fast - slow).abs().max())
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
    ap.add_argument("--compile", action="store_true", help="also time torch.compile")
    ap.add_argument("--reference", action="store_true", help="also time the plain reference")
    ap.add_argument("--out", type=Path, help="also write the JSON here")
    ap.add_argument("--scenario", help=argparse.SUPPRESS)
    ap.add_argument("--compiled", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.scenario:
        print(json.dumps(scenario(args.scenario, args.repeats, args.compiled)))
        return
    reps = 3 if args.quick else 5
    plan: list[tuple[str, int, bool]] = [
        ("matmul", 5, False),
        ("first_call", 1, False),
        ("sample_100", reps, False),
        ("sample_1000", reps, False),
        ("sample_8x100", reps, False),
        ("train_4x1000", max(3, reps - 2), False),
    ]
    if args.compile:
        plan += [
            ("first_call", 1, True),
            ("sample_100", reps, True),
            ("sample_1000", reps, True),
            ("sample_8x100", reps, True),
            ("train_4x1000", 3, True),
        ]
    if args.reference:
        plan.append(("reference_100", 1, False))
    results: dict[str, Any] = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "flop_estimates": flops(),
        "eager": {},
        "compiled": {},
    }
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    for name, repeats, compiled in plan:
        cmd = [sys.executable, __file__, "--scenario", name, "--repeats", str(repeats)]
        if compiled:
            cmd.append("--compiled")
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        if proc.returncode != 0:
            res: dict[str, Any] = {"error": proc.stderr.strip().splitlines()[-1:]}
        else:
            res = json.loads(proc.stdout.strip().splitlines()[-1])
        if name == "matmul":
            results["matmul_fp32_gflops"] = res.get("gflops")
            continue
        results["compiled" if compiled else "eager"][name] = res
        print(f"# {name}{' (compiled)' if compiled else ''}: {res}", file=sys.stderr)
    text = json.dumps(results, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()

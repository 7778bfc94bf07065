"""Benchmark the DMP rollout: reference Euler loop vs closed form vs a bare matrix product.

For each setting (B samples, D dimensions, N basis functions, T steps) it times, as medians
over repeats, forward and forward+backward of

- ``reference``: :func:`ndp_il.dmp.reference_rollout` (the Euler loop);
- ``fast``: :func:`ndp_il.dmp.rollout` with ``method="fast"`` (one matrix product);
- ``matmul``: a bare ``(B*D, N+3) @ (N+3, T+1)`` product with the layer's responses, the
  floor for ``fast``;
- ``clean``: the same product with a random matrix of that shape, which holds no subnormal
  numbers (the layer's responses must not either: subnormal operands slow CPU products
  several-fold, so ``fast/clean`` near ``fast/matmul`` shows that they are gone);

where forward+backward is the forward pass followed by the backward pass of a fixed random
upstream gradient (gradients w.r.t. ``w``, ``g``, ``y0``); and prints the ratios
``reference/fast`` and ``fast/matmul``. The targets (issue 2): fast at least 100x faster than
reference for forward+backward, and within 3x of the bare product.

Usage::

    python tools/bench_dmp.py [--repeats 50] [--threads 2] [--json]

With ``--json`` the last line is one JSON object with every figure and ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from ndp_il.dmp import impulse_responses, reference_rollout, rollout

SETTINGS = ((100, 2, 30, 300), (1000, 7, 10, 300))


def median_seconds(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def make_inputs(b: int, d: int, n: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(b, d, n, generator=gen) * 50
    g = torch.randn(b, d, generator=gen)
    y0 = torch.randn(b, d, generator=gen)
    dy0 = torch.zeros(b, d)
    return [t.requires_grad_(True) for t in (w, g, y0)] + [dy0]


def bench_setting(b: int, d: int, n: int, t: int, repeats: int) -> dict:
    w, g, y0, dy0 = make_inputs(b, d, n)
    k = impulse_responses(t, n, dtype=torch.float32)[0]
    clean = torch.randn(k.shape, generator=torch.Generator().manual_seed(1))
    subnormals = int(((k != 0) & (k.abs() < torch.finfo(k.dtype).tiny)).sum())
    u = torch.randn(b * d, n + 3, requires_grad=True)
    # forward+backward = forward, then backward of a fixed upstream gradient dL/dy, so that the
    # timing holds the layer alone (a loss on 2 M outputs would cost as much as the layer)
    grad_y = torch.randn(b, t + 1, d)
    grad_u = torch.randn(b * d, t + 1)

    def reference_fwd():
        with torch.no_grad():
            reference_rollout(w, g, y0, dy0, n_steps=t)

    def reference_bwd():
        reference_rollout(w, g, y0, dy0, n_steps=t).y.backward(grad_y)

    def fast_fwd():
        with torch.no_grad():
            rollout(w, g, y0, dy0, n_steps=t, method="fast")

    def fast_bwd():
        rollout(w, g, y0, dy0, n_steps=t, method="fast").backward(grad_y)

    def matmul_fwd():
        with torch.no_grad():
            u @ k.T

    def matmul_bwd():
        (u @ k.T).backward(grad_u)

    def clean_fwd():
        with torch.no_grad():
            u @ clean.T

    def clean_bwd():
        (u @ clean.T).backward(grad_u)

    slow_repeats = max(5, repeats // 5)
    row = {
        "setting": f"B={b} D={d} N={n} T={t}",
        "reference_fwd_ms": median_seconds(reference_fwd, slow_repeats) * 1e3,
        "reference_fwdbwd_ms": median_seconds(reference_bwd, slow_repeats) * 1e3,
        "fast_fwd_ms": median_seconds(fast_fwd, repeats) * 1e3,
        "fast_fwdbwd_ms": median_seconds(fast_bwd, repeats) * 1e3,
        "matmul_fwd_ms": median_seconds(matmul_fwd, repeats) * 1e3,
        "matmul_fwdbwd_ms": median_seconds(matmul_bwd, repeats) * 1e3,
        "clean_fwd_ms": median_seconds(clean_fwd, repeats) * 1e3,
        "clean_fwdbwd_ms": median_seconds(clean_bwd, repeats) * 1e3,
        "subnormals_in_responses": subnormals,
    }
    for phase in ("fwd", "fwdbwd"):
        row[f"reference_over_fast_{phase}"] = row[f"reference_{phase}_ms"] / row[f"fast_{phase}_ms"]
        row[f"fast_over_matmul_{phase}"] = row[f"fast_{phase}_ms"] / row[f"matmul_{phase}_ms"]
        row[f"fast_over_clean_{phase}"] = row[f"fast_{phase}_ms"] / row[f"clean_{phase}_ms"]
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    rows = [bench_setting(*setting, args.repeats) for setting in SETTINGS]
    header = (f"{'setting':<24}{'pass':<8}{'reference ms':>14}{'fast ms':>10}{'matmul ms':>11}"
              f"{'clean ms':>10}{'ref/fast':>10}{'fast/matmul':>13}{'fast/clean':>12}")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, float32, CPU; medians")
    print(header)
    for row in rows:
        for phase, label in (("fwd", "fwd"), ("fwdbwd", "fwd+bwd")):
            print(f"{row['setting']:<24}{label:<8}{row[f'reference_{phase}_ms']:>14.3f}"
                  f"{row[f'fast_{phase}_ms']:>10.3f}{row[f'matmul_{phase}_ms']:>11.3f}"
                  f"{row[f'clean_{phase}_ms']:>10.3f}"
                  f"{row[f'reference_over_fast_{phase}']:>10.1f}"
                  f"{row[f'fast_over_matmul_{phase}']:>13.2f}"
                  f"{row[f'fast_over_clean_{phase}']:>12.2f}")
    print("subnormal numbers in the float32 responses: "
          + ", ".join(f"{row['setting']}: {row['subnormals_in_responses']}" for row in rows))
    worst_speedup = min(row["reference_over_fast_fwdbwd"] for row in rows)
    worst_floor = max(row["fast_over_matmul_fwdbwd"] for row in rows)
    ok = worst_speedup >= 100 and worst_floor <= 3
    print(f"targets (fwd+bwd): reference/fast >= 100 -> {worst_speedup:.1f}; "
          f"fast/matmul <= 3 -> {worst_floor:.2f}; {'MET' if ok else 'MISSED'}")
    if args.json:
        summary = {"settings": rows, "min_reference_over_fast_fwdbwd": worst_speedup,
                   "max_fast_over_matmul_fwdbwd": worst_floor, "targets_met": ok}
        print(json.dumps(summary))


if __name__ == "__main__":
    main()

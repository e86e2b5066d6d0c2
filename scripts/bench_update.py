"""Time one UANOA gradient update (sample, double-DQN sequence loss, backward, Adam step).

Prints the median over ``--repeats`` updates per batch size, for the torch thread count given. The
replay is filled with random transitions of the training shape (64 lanes, 4000 steps, 13 rays);
sequences are 5 burn-in + 10 trained + n look-ahead steps (``--n-step``, 5 by default, 3 in the shipped recipe). ``--detach-burn-in``
also times each batch size with the burn-in run without autograd (``uanoa-train --detach-burn-in``);
``--aux-rays K`` also times updates that train a K-ray auxiliary head (``uanoa-train --aux-seen-rays``),
its loss over the steps before the look-ahead (the default) and over the whole sequence
(``--aux-over-look-ahead``). ``--compile`` also times each mode with both nets wrapped in
``torch.compile(net, dynamic=False)`` (their first updates, which compile, are among the 5 discarded).
``--quantiles N`` also times nets with an N-quantile head (``uanoa-train --quantiles``).
The first line names the CPU's kind and its float32 matrix-product throughput, which bounds an update.
``--bf16-embedding`` also times every net whose embedding multiplies in bfloat16 (``uanoa-train
--bf16-embedding``; measured faster on a CPU with AVX-512 BF16 and 3.3-3.7 times slower on an AVX2-only one).
The modes alternate, so that all meet the same machine load.

    OMP_NUM_THREADS=1 python scripts/bench_update.py --threads 1 --batch 32 64 128
    python scripts/bench_update.py --threads 2 --batch 32 64 128
    OMP_NUM_THREADS=1 python scripts/bench_update.py --threads 1 --batch 32 --aux-rays 24 --repeats 200
    OMP_NUM_THREADS=1 python scripts/bench_update.py --threads 1 --batch 32 --compile --repeats 100
    OMP_NUM_THREADS=1 python scripts/bench_update.py --threads 1 --batch 32 --quantiles 32 --repeats 100
    OMP_NUM_THREADS=1 python scripts/bench_update.py --threads 1 --batch 32 --quantiles 16 --bf16-embedding
    OMP_NUM_THREADS=1 python scripts/bench_update.py --threads 1 --batch 32 --quantiles 16 --n-step 3 --profile
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from policies.agents import NetConfig, build_net
from policies.base import N_ACTIONS
from policies.learner import sequence_loss
from policies.networks import cpu_has_native_bf16
from policies.replay import SequenceReplay
from policies.train import TrainConfig
from sim.observation import observation_size


def filled_replay(cfg: TrainConfig, obs_size: int, hidden: int, rng: np.random.Generator,
                  aux_rays: int = 0) -> SequenceReplay:
    replay = SequenceReplay(cfg.replay_steps, cfg.lanes, obs_size, hidden, aux_size=aux_rays)
    for t in range(cfg.replay_steps):
        replay.add(rng.random((cfg.lanes, obs_size), dtype=np.float32), np.zeros((cfg.lanes, hidden), np.float32),
                   rng.integers(0, N_ACTIONS, cfg.lanes), rng.random(cfg.lanes, dtype=np.float32),
                   (rng.random(cfg.lanes) < 0.02).astype(np.float32),
                   np.arange(cfg.lanes) + cfg.lanes * (t // 40), np.full(cfg.lanes, t % 40),
                   aux_targets=rng.random((cfg.lanes, aux_rays), dtype=np.float32))
    return replay


MATRIX_PRODUCTS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")
"""The profiler's names of the matrix-product kernels (self time, so none is counted twice)."""


def matmul_gflops(threads: int, repeats: int = 200) -> float:
    """float32 matrix-product throughput (GFLOPS, median) at the shape of the embedding's middle layer
    over one update's rows (32 sequences × 18 steps = 576 rows, 256 → 256): what bounds an update on
    this CPU once the layers are large enough to keep it busy."""
    torch.set_num_threads(threads)
    a, b = torch.randn(576, 256), torch.randn(256, 256)
    times = []
    for _ in range(repeats + 20):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * 576 * 256 * 256 / float(np.median(times[20:])) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--detach-burn-in", action="store_true",
                    help="also time updates whose burn-in runs without autograd")
    ap.add_argument("--compile", action="store_true",
                    help="also time every mode with both nets wrapped in torch.compile (inductor)")
    ap.add_argument("--aux-rays", type=int, default=0,
                    help="also time updates that train an auxiliary head of this many outputs, its "
                         "loss before the look-ahead and over the whole sequence")
    ap.add_argument("--quantiles", type=int, default=0,
                    help="also time nets whose head gives this many quantiles per command (QR-DQN)")
    ap.add_argument("--bf16-embedding", action="store_true",
                    help="also time every net with its embedding layers multiplying in bfloat16")
    ap.add_argument("--n-step", type=int, default=TrainConfig.n_step,
                    help=f"n-step return, which sets the look-ahead steps (default: TrainConfig's, {TrainConfig.n_step}; "
                         "the shipped recipe's is 3)")
    ap.add_argument("--profile", action="store_true",
                    help="also run --repeats updates of each mode under torch's profiler and print the share of "
                         "their time in matrix products (" + ", ".join(MATRIX_PRODUCTS) + ")")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = TrainConfig(n_step=args.n_step)
    net_cfg = NetConfig(head_units=cfg.head_units, prev_action=cfg.prev_action, aux_outputs=args.aux_rays)
    online, target = build_net("uanoa", net_cfg), build_net("uanoa", net_cfg)
    rng = np.random.default_rng(0)
    replay = filled_replay(cfg, observation_size(13), online.initial_hidden(1).shape[-1], rng, args.aux_rays)
    print(f"torch threads {args.threads}; median of {args.repeats} updates; CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}, native bfloat16 {'yes' if cpu_has_native_bf16() else 'no'}; "
          f"float32 matrix products (576 × 256 × 256) at {matmul_gflops(args.threads):.1f} GFLOPS")
    modes = {"": {}}
    if args.detach_burn_in:
        modes[", burn-in without autograd"] = {"detach_burn_in": True}
    if args.aux_rays:
        aux = {f", {args.aux_rays}-ray aux head{label}": {**options, "aux_weight": 1.0}
               for label, options in modes.items()}
        modes.update(aux)
        modes.update({f"{label} over the look-ahead": {**options, "aux_over_look_ahead": True}
                      for label, options in aux.items()})
    nets = {"": (online, target)}
    configs = {"": net_cfg}
    if args.compile:  # the compiled modules share the plain ones' parameters, so the optimiser steps both
        nets[", torch.compile"] = (torch.compile(online, dynamic=False), torch.compile(target, dynamic=False))
    if args.quantiles:
        q_cfg = NetConfig(head_units=cfg.head_units, prev_action=cfg.prev_action, quantiles=args.quantiles)
        nets[f", {args.quantiles}-quantile head"] = (build_net("uanoa", q_cfg), build_net("uanoa", q_cfg))
        configs[f", {args.quantiles}-quantile head"] = q_cfg
    if args.bf16_embedding:  # fresh nets of each shape, with the flag that training sets
        for label in [label for label in nets if "compile" not in label]:
            pair = (build_net("uanoa", configs[label]), build_net("uanoa", configs[label]))
            for net in pair:
                net.bf16_embedding = True
            nets[f"{label}, bf16 embedding"] = pair
    # one optimiser per parameter set (a compiled pair shares the plain pair's parameters)
    optimisers = {label: torch.optim.Adam(pair[0].parameters(), lr=cfg.lr, fused=True) for label, pair in nets.items()
                  if "compile" not in label}
    optimisers[", torch.compile"] = optimisers[""]
    runs = {f"{label}{net_label}": (options, pair, optimisers[net_label]) for label, options in modes.items()
            for net_label, pair in nets.items() if not (options and ("quantile" in net_label or "bf16" in net_label))}
    def update(batch: int, options: dict, run_online, run_target, opt) -> None:
        b = replay.sample(rng, batch, cfg.burn_in, cfg.learn_len, cfg.n_step)
        loss, _ = sequence_loss(run_online, run_target, b, cfg.gamma, True, cfg.n_step, **options)
        opt.zero_grad()
        loss.backward()
        opt.step()

    for batch in args.batch:
        times: dict[str, list[float]] = {label: [] for label in runs}
        for _ in range(args.repeats + 5):
            for label, (options, (run_online, run_target), opt) in runs.items():
                t0 = time.perf_counter()
                update(batch, options, run_online, run_target, opt)
                times[label].append(time.perf_counter() - t0)
        for label in runs:
            print(f"batch {batch:4d}: {1e3 * np.median(times[label][5:]):6.1f} ms per update{label}")
        if args.profile:
            for label, (options, (run_online, run_target), opt) in runs.items():
                with torch.profiler.profile() as prof:
                    for _ in range(args.repeats):
                        update(batch, options, run_online, run_target, opt)
                events = prof.key_averages()
                total = sum(e.self_cpu_time_total for e in events)
                products = sum(e.self_cpu_time_total for e in events if e.key in MATRIX_PRODUCTS)
                print(f"batch {batch:4d}: {100 * products / total:5.1f} % of the time in matrix products{label}")


if __name__ == "__main__":
    main()

"""Forward + backward time of one message-passing layer per aggregation, PPO-minibatch sized.

    OMP_NUM_THREADS=1 python benchmarks/message_passing.py [--batch 2000] [--n 9] [--repeats 15]

Also times DGNN's message MLP the direct way (the MLP on every ``[n, n]`` pair of
differences, as before the factorised form of ``AFORMessagePassing``), on the same inputs and
weights, alternating with the factorised one, and checks that both give the same output.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

import torch

from afor_trl.modules import AGGREGATIONS, AFORMessagePassing, radius_graph


def direct_dgnn(mp: AFORMessagePassing, z: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    adjacency = radius_graph(positions, mp.comm_radius).to(z.dtype)
    differences = z.unsqueeze(-3) - z.unsqueeze(-2)  # [..., i, j, F] = z_j − z_i
    return mp.weight(z) + (mp.message(differences) * adjacency.unsqueeze(-1)).sum(-2)


def timed(fn, z, positions) -> float:
    tick = time.perf_counter()
    fn(z, positions).sum().backward()
    return time.perf_counter() - tick


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=2000)
    p.add_argument("--n", type=int, default=9)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--repeats", type=int, default=15)
    args = p.parse_args()
    torch.manual_seed(0)
    z = torch.randn(args.batch, args.n, args.width, requires_grad=True)
    positions = 2 * torch.rand(args.batch, args.n, 2)
    print(
        f"batch {args.batch}, n {args.n}, width {args.width}, {torch.get_num_threads()} thread(s)"
    )
    for aggregation in AGGREGATIONS:
        mp = AFORMessagePassing(
            args.width, comm_radius=2.0, aggregation=aggregation, message_cells=args.width
        )
        times = [timed(mp, z, positions) for _ in range(args.repeats)]
        print(f"{aggregation:10s} median {1000 * statistics.median(times):7.1f} ms")
        if aggregation == "dgnn":
            assert torch.allclose(mp(z, positions), direct_dgnn(mp, z, positions), atol=1e-4)
            new, old = [], []
            for _ in range(args.repeats):  # alternating, so that machine load hits both
                new.append(timed(mp, z, positions))
                old.append(timed(functools.partial(direct_dgnn, mp), z, positions))
            ratio = statistics.median(old) / statistics.median(new)
            print(
                f"dgnn direct median {1000 * statistics.median(old):7.1f} ms, factorised "
                f"{1000 * statistics.median(new):7.1f} ms: {ratio:.2f}x"
            )


if __name__ == "__main__":
    main()

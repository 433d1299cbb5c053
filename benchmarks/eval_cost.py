"""Wall time of a training run's end-of-run test: every test cell evaluated one after another
(``evaluate_cell`` on each) against the batched evaluation (``evaluate``: the cells of one team
size and segment class stepped as one env, ended episodes dropped from it).

The two take turns, a whole test each, so that both see the same load on a shared machine; the
script prints each one's time per turn, the median of the paired ratios, and checks that the
two give the same rows.

    python benchmarks/eval_cost.py [--checkpoint FILE] [--repeats 1] [--episodes 100]
        [--sizes 3 5 7 9] [--corridors random narrowing ...] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from afor_trl.evaluation import evaluate, evaluate_cell, load_method, run_test_cells

REPO = Path(__file__).resolve().parent.parent
DEFAULT = REPO / "checkpoints" / "default" / "afor_wedge_n3-5-7-9_random_s0.pt"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=DEFAULT)
    parser.add_argument("--repeats", type=int, default=1, help="turns of each")
    parser.add_argument("--episodes", type=int, default=100, help="per cell")
    parser.add_argument("--sizes", type=int, nargs="*", help="team sizes (default: the run's)")
    parser.add_argument("--corridors", nargs="*", help="test corridors (default: all)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    method = load_method([args.checkpoint])
    cells = [
        c
        for c in run_test_cells(method.config)
        if (not args.sizes or c[2] in args.sizes) and (not args.corridors or c[0] in args.corridors)
    ]
    print(
        f"{args.checkpoint.name}: {len(cells)} cells × {args.episodes} episodes, "
        f"seeding=run, {args.threads} thread(s)"
    )
    options = dict(episodes=args.episodes, split="test", seeding="run")
    times: dict[str, list[float]] = {"cell by cell": [], "batched": []}
    rows = {}
    for turn in range(args.repeats):
        for name in times:
            tick = time.perf_counter()
            if name == "batched":
                rows[name] = evaluate(method, cells, **options)
            else:
                rows[name] = [evaluate_cell(method, c, **options)[0] for c in cells]
            times[name].append(time.perf_counter() - tick)
            print(f"turn {turn}: {name} {times[name][-1]:.1f} s", flush=True)
    ratios = [a / b for a, b in zip(times["cell by cell"], times["batched"], strict=True)]
    for name, values in times.items():
        print(f"{name}: median {statistics.median(values):.1f} s")
    print(
        f"batched speed-up: median {statistics.median(ratios):.2f}× "
        f"(turns: {', '.join(f'{r:.2f}' for r in ratios)})"
    )
    same = rows["cell by cell"] == rows["batched"]
    print(f"rows identical: {same}")
    if not same:
        raise SystemExit("the batched rows differ from the cell-by-cell ones")


if __name__ == "__main__":
    main()

"""Decentralised execution as the radio gets worse (issue 11, item 3).

    python benchmarks/decentralised.py --episodes 100 --out results/decentralised.md

AFOR and DGNN policies of ``checkpoints/`` (every training seed there), wedges of 5, on
``narrowing`` and held-out ``random`` corridors: centralised (as trained), then each robot on
its own observation and the messages it receives (``afor_trl.decentralised``), as the range
shrinks below the trained 2 m, as messages are lost, and as they arrive late. Same episodes in
every row.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch

from afor_trl.decentralised import Communication
from afor_trl.evaluate import evaluate_method, format_ci, summarise
from afor_trl.experiments import shipped_method

REPO = Path(__file__).resolve().parent.parent
SETTINGS = [
    None,
    Communication(),
    Communication(comm_radius=1.0),
    Communication(comm_radius=0.6),
    Communication(drop=0.25),
    Communication(drop=0.5),
    Communication(drop=0.9),
    Communication(delay=2),
    Communication(delay=5),
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--formation", default="wedge")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    torch.set_num_threads(1)
    tick = time.perf_counter()
    lines = [
        "# Decentralised execution: range, message loss, latency",
        "",
        f"`python benchmarks/decentralised.py --episodes {args.episodes} --out {args.out}` on "
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()} CPU, one torch thread. "
        f"{args.formation} of 5, {args.episodes} test-split episodes per cell and training seed "
        "(the same in every row), deterministic policies; means with 95 % intervals over seeds "
        "and episodes. *central*: one computation for the team, as trained (radius graph of "
        "2 m); the others: each robot on its own observation and what it receives, R the "
        "radio's range, drop the probability that a message is lost, delay the steps (50 ms "
        "each) a message takes.",
        "",
        "| method | seeds | corridor | execution | SR % | team SR % | CFI δ=0.5 | accel (m/s²) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in ("afor", "dgnn"):
        method = shipped_method(name, args.formation, REPO / "checkpoints" / "no_layer")
        if method is None:
            lines.append(f"| {name} | 0 | – | no policy file in checkpoints/ | | | | |")
            continue
        for corridor in ("narrowing", "random"):
            for comm in SETTINGS:
                scores, _ = evaluate_method(
                    method, args.formation, corridor, 5, episodes=args.episodes, communication=comm
                )
                r = summarise(method, args.formation, corridor, 5, scores)
                how = "central" if comm is None else comm.describe(method.config.model.comm_radius)
                lines.append(
                    f"| {name} | {len(method.seeds)} | {corridor} | {how} | "
                    f"{format_ci(r['sr'], r['sr_ci'])} | {r['team_sr']:.1f} | "
                    f"{format_ci(r['cfi']['0.5'], r['cfi_ci']['0.5'])} | {r['osc_accel']:.3f} |"
                )
                print(lines[-1], flush=True)
    lines += ["", f"Evaluation took {(time.perf_counter() - tick) / 60:.1f} min.", ""]
    args.out.write_text("\n".join(lines))


if __name__ == "__main__":
    main()

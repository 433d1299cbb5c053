"""What noise and a failing robot cost the shipped policies (issue 11, item 4).

    python benchmarks/robustness.py --episodes 100 --out results/robustness.md

The AFOR policies of ``checkpoints/`` (three training seeds per formation), 5 robots, on
``narrowing`` and held-out ``random`` corridors, each under one perturbation at a time
(``afor_trl.evaluate.Perturbation``): Gaussian observation noise, Gaussian command noise, and
one robot (the last slot, a follower) that stops responding 2 s into the episode. Every row
uses the same episodes as its unperturbed baseline; the cost is the difference. Corridors
never seen in training: ``results/generalisation.md`` (bridge, curved, the user corridor).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch

from afor_trl.evaluate import Perturbation, evaluate_method, format_ci, summarise
from afor_trl.experiments import shipped_method

REPO = Path(__file__).resolve().parent.parent
PERTURBATIONS = [
    Perturbation(),
    Perturbation(obs_noise=0.02),
    Perturbation(obs_noise=0.05),
    Perturbation(obs_noise=0.1),
    Perturbation(action_noise=0.1),
    Perturbation(action_noise=0.3),
    Perturbation(stall_robot=4, stall_step=40),
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--formations", nargs="+", default=["circle", "wedge", "line"])
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    torch.set_num_threads(1)
    tick = time.perf_counter()
    lines = [
        "# Robustness: noise and a robot that stops",
        "",
        f"`python benchmarks/robustness.py --episodes {args.episodes} --out {args.out}` on "
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()} CPU, one torch thread. AFOR, the "
        f"shipped policies (3 training seeds), 5 robots, {args.episodes} test-split episodes per "
        "cell and seed (the same for every perturbation), deterministic policies; means with "
        "95 % intervals over seeds and episodes; Δ against the unperturbed row. Observation "
        "noise is added to every feature in its own units (m, m/s, unit-vector components); "
        "the stalled robot is slot 4 (a follower), commanded zero from step 40 (2 s) on: its "
        "teammates still see it, and it can no longer reach its goal, so SR ≤ 80 % and team "
        "SR = 0 there by construction: read what happens to the other four.",
        "",
        "| formation | corridor | perturbation | SR % | ΔSR | team SR % | CFI δ=0.5 | ΔCFI | "
        "accel (m/s²) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for formation in args.formations:
        method = shipped_method("afor", formation, REPO / "checkpoints" / "no_layer")
        for corridor in ("narrowing", "random"):
            base = None
            for perturbation in PERTURBATIONS:
                scores, _ = evaluate_method(
                    method,
                    formation,
                    corridor,
                    5,
                    episodes=args.episodes,
                    perturbation=perturbation,
                )
                r = summarise(method, formation, corridor, 5, scores)
                base = base or r
                lines.append(
                    f"| {formation} | {corridor} | {perturbation.describe()} | "
                    f"{format_ci(r['sr'], r['sr_ci'])} | {r['sr'] - base['sr']:+.1f} | "
                    f"{r['team_sr']:.1f} | {r['cfi']['0.5']:.1f} | "
                    f"{r['cfi']['0.5'] - base['cfi']['0.5']:+.1f} | {r['osc_accel']:.3f} |"
                )
                print(lines[-1], flush=True)
    lines += ["", f"Evaluation took {(time.perf_counter() - tick) / 60:.1f} min.", ""]
    args.out.write_text("\n".join(lines))


if __name__ == "__main__":
    main()

"""Holonomic-trained policies driven on differential-drive robots (issue 11, item 2).

    python benchmarks/differential_drive.py --episodes 100 --out results/differential_drive.md

The shipped AFOR policies (three training seeds per formation) and L&F, 5 robots, on
``narrowing`` and held-out ``random`` corridors, each executed by holonomic robots (as trained)
and by differential-drive robots (``env.drive=differential``: Husky-like unicycles that turn
towards the command and drive along their heading, ``envs.drive``), on the same episodes.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch

from afor_trl.evaluate import evaluate_method, format_ci, lf_method, summarise
from afor_trl.experiments import shipped_method

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    torch.set_num_threads(1)
    tick = time.perf_counter()
    lines = [
        "# Holonomic-trained policies on differential-drive robots",
        "",
        f"`python benchmarks/differential_drive.py --episodes {args.episodes} --out {args.out}`"
        f" on {time.strftime('%Y-%m-%d')}, {platform.machine()} CPU, one torch thread. "
        f"{args.episodes} test-split episodes per cell and seed (the same for both drives), "
        "5 robots, deterministic policies; means with 95 % intervals over seeds and episodes. "
        "differential: each robot a Husky-like unicycle (0.555 m track, 0.165 m wheels, "
        "wheel speeds ≤ 1 m/s equivalent, yaw rate 4·heading error, reversing allowed), "
        "executing the velocity command through `envs.drive.DifferentialDrive`.",
        "",
        "| formation | method | corridor | drive | SR % | team SR % | CFI δ=0.5 | accel (m/s²) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for formation in ("circle", "wedge", "line"):
        afor = shipped_method("afor", formation, REPO / "checkpoints" / "no_layer")
        for corridor in ("narrowing", "random"):
            for drive in ("holonomic", "differential"):
                for method in (afor, lf_method(formation, 5)):
                    method.config.env.drive = drive
                    scores, _ = evaluate_method(
                        method, formation, corridor, 5, episodes=args.episodes
                    )
                    r = summarise(method, formation, corridor, 5, scores)
                    lines.append(
                        f"| {formation} | {r['method']} ({len(r['train_seeds']) or '–'} seeds) | "
                        f"{corridor} | {drive} | {format_ci(r['sr'], r['sr_ci'])} | "
                        f"{r['team_sr']:.1f} | {format_ci(r['cfi']['0.5'], r['cfi_ci']['0.5'])} | "
                        f"{r['osc_accel']:.3f} |"
                    )
                    print(lines[-1], flush=True)
    lines += ["", f"Evaluation took {(time.perf_counter() - tick) / 60:.1f} min.", ""]
    args.out.write_text("\n".join(lines))


if __name__ == "__main__":
    main()

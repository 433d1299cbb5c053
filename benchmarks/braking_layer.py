"""What the braking layer (``env.safety=brake``) does, and what the policies add to it.

    python benchmarks/braking_layer.py --episodes 100 --out results/braking_layer.md \
        [--variant checkpoints/variants/brake] [--formations circle wedge line] [--sizes 5]

On the same test-split episodes per cell (``afor_trl.evaluate``'s seeds): the shipped AFOR
policies (three training seeds per formation, trained without the layer) executed without and
with it; the policies of ``--variant`` (trained with it) executed with it; and two scripted
controllers with and without it: L&F (the paper's baseline) and greedy (every robot straight
to its own waypoint at full speed, no formation: what the layer alone achieves). SR counts a
robot only if it reached its goal with no blocked move, so the layer's stops are not
collisions but its failures to stop are. The formation figures (CFI, formation error) are what
tell a policy that adapts its formation from one that merely gets through.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from afor_trl.evaluate import evaluate_method, format_ci, lf_method, summarise
from afor_trl.experiments import shipped_method

REPO = Path(__file__).resolve().parent.parent
CORRIDORS = ("narrowing", "bridge", "curved", "random", "user")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--formations", nargs="+", default=["circle", "wedge", "line"])
    p.add_argument("--corridors", nargs="+", default=list(CORRIDORS), choices=CORRIDORS)
    p.add_argument("--sizes", type=int, nargs="+", default=[5])
    p.add_argument("--variant", type=Path, help="a folder of AFOR policies trained with brake")
    p.add_argument(
        "--methods",
        nargs="+",
        default=["shipped", "variant", "lf", "greedy"],
        choices=["shipped", "variant", "lf", "greedy"],
    )
    p.add_argument("--out", type=Path, required=True, help="OUT (.md) and OUT.json are written")
    args = p.parse_args()
    torch.set_num_threads(1)
    tick = time.perf_counter()
    lines = [
        "# The braking layer: shipped policies, policies trained with it, scripted controllers",
        "",
        f"`python benchmarks/braking_layer.py --episodes {args.episodes} --out {args.out}"
        + (f" --variant {args.variant}" if args.variant else "")
        + f"` on {time.strftime('%Y-%m-%d')}, {platform.machine()} CPU, one torch thread. "
        f"{args.episodes} test-split episodes per cell and seed (the same for every row of a "
        "cell), deterministic policies; means with 95 % intervals over seeds and episodes. "
        "trained / executed: `env.safety` in training and in this evaluation.",
        "",
        "| formation | corridor | n | method | trained | executed | SR % | team SR % | "
        "CFI δ=0.1 | formation error (m) | accel (m/s²) |",
        "|---|---|---:|---|---|---|---|---:|---|---:|---:|",
    ]
    rows = []
    for formation in args.formations:
        runs = []
        if "shipped" in args.methods:
            shipped = shipped_method("afor", formation, REPO / "checkpoints" / "no_layer")
            runs += [(shipped, "none", s) for s in ("none", "brake")]
        if "variant" in args.methods and args.variant:
            runs.append((shipped_method("afor", formation, args.variant), "brake", "brake"))
        for corridor in args.corridors:
            for n in args.sizes:
                scripted = [
                    (lf_method(formation, n, name=m), "–", s)
                    for m in ("lf", "greedy")
                    if m in args.methods
                    for s in ("none", "brake")
                ]
                for method, trained, safety in [*runs, *scripted]:
                    method.config.env.safety = safety
                    scores, _ = evaluate_method(
                        method, formation, corridor, n, episodes=args.episodes
                    )
                    r = summarise(method, formation, corridor, n, scores)
                    r.update(trained_safety=trained, safety=safety)
                    rows.append(r)
                    seeds = len(r["train_seeds"]) or "–"
                    lines.append(
                        f"| {formation} | {corridor} | {n} | {r['method']} ({seeds} seeds) | "
                        f"{trained} | {safety} | {format_ci(r['sr'], r['sr_ci'])} | "
                        f"{r['team_sr']:.1f} | {format_ci(r['cfi']['0.1'], r['cfi_ci']['0.1'])} "
                        f"| {r['formation_error']:.3f} | {r['osc_accel']:.3f} |"
                    )
                    print(lines[-1], flush=True)
    lines += ["", f"Evaluation took {(time.perf_counter() - tick) / 60:.1f} min.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text("\n".join(lines))
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

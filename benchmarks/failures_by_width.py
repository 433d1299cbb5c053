"""Where a policy fails on held-out random corridors: SR by the corridor's narrowest width,
its total turning and its length.

    python benchmarks/failures_by_width.py checkpoints/no_layer/afor_wedge_n3-5-7-9_random_s0.pt \
        --formation wedge --sizes 5 9 --episodes 200 --out results/failures_by_width.md

Episodes come from the test split (``afor_trl.evaluate.evaluate_method``, deterministic policy,
``--block`` selects a seed block other than the reported cells'). Per team size: robot SR,
robots at their goal, robots with a robot–robot or a wall collision event (either fails a
robot that reaches its goal), team success and time-outs, then the same split by the narrowest
free width of the corridor (wall to wall, m), by its total turning (terciles) and by its length
(halves). ``--max-steps`` lengthens the episodes, to tell slow teams from stuck ones.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from afor_trl.evaluate import evaluate_method, load_method

WIDTH_BINS = ((0.0, 0.8), (0.8, 0.95), (0.95, 1.1), (1.1, 1.4), (1.4, float("inf")))


def corridor_shape(corridor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``[E]`` narrowest width, total turning (rad) and length (m) of each episode's corridor."""
    seg = corridor.centreline[:, 1:] - corridor.centreline[:, :-1]
    heading = torch.atan2(seg[..., 1], seg[..., 0])
    turn = (heading[:, 1:] - heading[:, :-1]).abs().sum(1)
    return corridor.min_width(), turn, seg.norm(dim=-1).sum(1)


def rows_for(ep, n: int, max_steps: int) -> list[str]:
    """The table's rows for the episodes ``ep`` of ``n`` robots (time-outs: ``max_steps``)."""
    width, turn, length = corridor_shape(ep.corridor)
    sr = ep.success.float().mean(1)
    arrived = (ep.arrived_at >= 0).float().mean(1)
    team = ep.success.all(1).float()
    timeout = (ep.steps >= max_steps).float()
    robot_hit = ep.robot_hit.float().mean(1)
    wall_hit = ep.wall_hit.float().mean(1)

    def row(label: str, keep: torch.Tensor) -> str:
        k = int(keep.sum())
        if k == 0:
            return f"| {n} | {label} | 0 |" + " |" * 6
        figures = (sr, arrived, robot_hit, wall_hit, team, timeout)
        return (
            f"| {n} | {label} | {k} | "
            + " | ".join(f"{100 * x[keep].mean():.1f}" for x in figures)
            + " |"
        )

    out = [row("all", torch.ones_like(sr, dtype=torch.bool))]
    for lo, hi in WIDTH_BINS:
        out.append(row(f"narrowest width [{lo:g}, {hi:g}) m", (width >= lo) & (width < hi)))
    q1, q2 = turn.quantile(torch.tensor([1 / 3, 2 / 3])).tolist()
    out.append(row(f"turning < {q1:.2f} rad", turn < q1))
    out.append(row(f"turning {q1:.2f}–{q2:.2f} rad", (turn >= q1) & (turn < q2)))
    out.append(row(f"turning ≥ {q2:.2f} rad", turn >= q2))
    mid = float(length.median())
    out.append(row(f"length < {mid:.2f} m", length < mid))
    out.append(row(f"length ≥ {mid:.2f} m", length >= mid))
    return out


def run_lengths(hits: torch.Tensor) -> torch.Tensor:
    """Lengths of the runs of consecutive ``True`` along dim 1 of ``[E, T, n]``, all runs."""
    h = hits.transpose(1, 2).reshape(-1, hits.shape[1]).long()  # [E·n, T]
    edges = torch.diff(torch.nn.functional.pad(h, (1, 1)), dim=1)  # +1 at starts, −1 after ends
    _, starts = (edges == 1).nonzero(as_tuple=True)
    _, ends = (edges == -1).nonzero(as_tuple=True)  # same row order, one end per start
    return ends - starts


def blocked_row(ep, n: int) -> str:
    """How robot–robot collision events happen: robots with one, blocked steps per such robot
    and per run of consecutive blocked steps (a blocked robot does not move), then the speed of
    the move before a robot's first blocked one, the step of it and the free width there."""
    hits = ep.robot_hits
    hit = hits.any(1)
    if not hit.any():
        return f"| {n} | 0.0 |" + " |" * 5
    runs = run_lengths(hits).float()
    first = hits.float().argmax(1)  # [E, n], the step of the first blocked move
    e, i = hit.nonzero(as_tuple=True)
    t = first[e, i]
    before = (t - 1).clamp_min(0)
    speed = (ep.position[e, before + 1, i] - ep.position[e, before, i]).norm(dim=-1) / ep.dt
    speed = torch.where(t > 0, speed, torch.zeros_like(speed))
    at = ep.position[e, t, i]  # where the robot was when its move was blocked
    _, free, _, inside = ep.corridor.index(e).project(at.unsqueeze(1))
    q = torch.tensor([0.1, 0.5, 0.9])
    s10, s50, s90 = speed.quantile(q).tolist()
    w = free[inside].median().item() if inside.any() else float("nan")
    return (
        f"| {n} | {100 * hit.float().mean():.1f} | {hits.sum(1)[hit].float().mean():.0f} | "
        f"{runs.mean():.0f} | {s50:.2f} ({s10:.2f}–{s90:.2f}) | {t.float().median():.0f} | "
        f"{w:.2f} |"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", type=Path, help="a policy file or checkpoint")
    p.add_argument("--formation", required=True)
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 9])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--block", type=int, default=7, help="test-split seed block")
    p.add_argument(
        "--max-steps",
        type=int,
        help="episode limit (default: the policy's env.max_steps); a longer one tells "
        "teams that are slow from teams that are stuck",
    )
    p.add_argument("--out", type=Path, help="append the table to this markdown file")
    args = p.parse_args()
    if args.max_steps is not None and args.max_steps < 1:
        p.error(f"--max-steps must be >= 1, got {args.max_steps}")
    torch.set_num_threads(1)
    method = load_method([args.policy])
    if args.max_steps is not None:
        env = dataclasses.replace(method.config.env, max_steps=args.max_steps)
        method = dataclasses.replace(method, config=dataclasses.replace(method.config, env=env))
    lines = [
        f"`{args.policy}`, {args.formation}, {args.episodes} test-split episodes per size "
        f"(block {args.block}), {method.config.env.max_steps}-step episodes, deterministic "
        "policy; %:",
        "",
        "| n | corridors | episodes | SR | at goal | hit a robot | hit a wall | team success "
        "| time-outs |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    blocked = [
        "",
        "Robot–robot collision events: robots with one (%), blocked steps per such robot, per run "
        "of consecutive blocked steps, then at each robot's first: the speed of its move before "
        "(m/s, median and 10–90 %), the step, and the free width where it was (m, median):",
        "",
        "| n | robots | blocked steps | per run | speed before | step | free width |",
        "|---:|---:|---:|---:|---|---:|---:|",
    ]
    for n in args.sizes:
        _, ep = evaluate_method(
            method, args.formation, "random", n, episodes=args.episodes, seed=args.block
        )
        lines += rows_for(ep, n, method.config.env.max_steps)
        blocked.append(blocked_row(ep, n))
    text = "\n".join(lines + blocked) + "\n"
    print(text)
    if args.out is not None:
        with args.out.open("a") as f:
            f.write("\n" + text)


if __name__ == "__main__":
    main()

"""Env-steps/s of the raw simulator, of ``CorridorFormationEnv.step`` and of VMAS ``navigation``.

One env-step is one step of one sub-env with all its robots. Each configuration runs in a fresh
subprocess so that its peak memory (RSS growth over the bare interpreter with torch imported,
or CUDA peak allocation) is its own. Times are medians over ``--repeats`` blocks of ``--steps``
steps, after a warm-up, with random actions drawn beforehand.

    python benchmarks/env_throughput.py                      # the full table
    python benchmarks/env_throughput.py --num-envs 1024 --n-robots 5 --repeats 9
    python benchmarks/env_throughput.py --safety brake --no-vmas   # with the braking layer
    python benchmarks/env_throughput.py --layer-cost --threads 1  # what the braking layer costs
    python benchmarks/env_throughput.py --interleaved --threads 1 --n-robots 5  # against VMAS

``--layer-cost`` reports instead, per team (``--teams``, default a wedge of 5 and a line of 9)
and ``--num-envs`` (default 1024), what the braking layer costs per ``CorridorFormationSim.step``
on ``--corridor`` (default ``random``) corridors: the step with the layer over the step
without it, two sims stepped in turn in one process (blocks A, B, A, B, ...; medians, the
ratio also as the median of the block pairs' ratios, which is robust to a noisy machine), and
where the time of each goes (``per component``: the step's parts, the layer split into finding
the segments near each robot, ``WallTable.near``, and the rest). ``--commands diagonal``
(default) commands every robot at 0.8 m/s along each axis (1 m/s once clipped: teams pile into
walls and each other); ``random`` draws uniform commands in the action box; ``--reset-share``
resets that share of the sub-envs between steps (untimed), as a rollout does.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def _time_blocks(step, steps: int, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        step(0)
    blocks = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(steps):
            step(i)
        blocks.append((time.perf_counter() - t0) / steps)
    return statistics.median(blocks)


def _stepper(kind: str, num_envs: int, n_robots: int, args: dict):
    """A function ``step(i)`` that steps ``kind`` (``sim``, ``torchrl`` or ``vmas``) once with
    the ``i``-th of a pool of random actions drawn beforehand."""
    import torch

    device = torch.device(args["device"])
    gen = torch.Generator().manual_seed(0)
    pool = 16
    if kind == "vmas":
        import vmas

        env = vmas.make_env(
            "navigation",
            num_envs=num_envs,
            device=device,
            continuous_actions=True,
            n_agents=n_robots,
            seed=0,
        )
        env.reset()
        acts = [
            [(2 * torch.rand(num_envs, 2, generator=gen) - 1).to(device) for _ in range(n_robots)]
            for _ in range(pool)
        ]

        def step(i: int) -> None:
            env.step(acts[i % pool])
    else:
        from afor_trl import CorridorFormationEnv
        from envs import CorridorFormationSim

        acts = [
            (2 * torch.rand(num_envs, n_robots, 2, generator=gen) - 1).to(device)
            for _ in range(pool)
        ]
        if kind == "sim":
            sim = CorridorFormationSim(
                num_envs, n_robots, "wedge", "narrowing", device, seed=0, safety=args["safety"]
            )

            def step(i: int) -> None:
                sim.step(acts[i % pool])
                sim.observation()
        else:
            env = CorridorFormationEnv(
                num_envs, n_robots, "wedge", "narrowing", device, seed=0, safety=args["safety"]
            )
            tds = []
            for a in acts:
                td = env.reset()
                td.set(("agents", "action"), a)
                tds.append(td)

            def step(i: int) -> None:
                # As in a rollout: the input holds no "next" (step_mdp drops it).
                env.step(tds[i % pool]).del_("next")

    return step


def _measure(kind: str, num_envs: int, n_robots: int, args: dict, out) -> None:
    sys.path.insert(0, str(ROOT))
    import torch

    torch.set_num_threads(args["threads"])
    device = torch.device(args["device"])
    base = _rss_mb()
    step = _stepper(kind, num_envs, n_robots, args)
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        inner = step

        def step(i: int) -> None:
            inner(i)
            if i == args["steps"] - 1:
                torch.cuda.synchronize()

    sec = _time_blocks(step, args["steps"], args["repeats"], args["warmup"])
    if device.type == "cuda":
        mem = torch.cuda.max_memory_allocated() / 2**20
    else:
        mem = _rss_mb() - base
    out.send((num_envs / sec, mem))


# The parts of CorridorFormationSim.step (envs.scenario), timed by wrapping the sim's own
# callables: (label, attribute of the sim). waypoints.advance is wrapped at module level.
STEP_PARTS = (
    ("command", "_command"),
    ("braking layer", "_brake"),
    ("drive", "_drive_velocity"),
    ("dynamics", "_dynamics"),
    ("rewards", "_compute_rewards"),
    ("done", "_done"),
)


def _timed(fn, totals: dict, label: str):
    def wrapper(*a, **k):
        t0 = time.perf_counter()
        out = fn(*a, **k)
        totals[label] = totals.get(label, 0.0) + time.perf_counter() - t0
        return out

    return wrapper


def _layer_cost(formation: str, n: int, num_envs: int, args: dict) -> None:
    """The braking layer's cost report for one team and batch (module docstring)."""
    sys.path.insert(0, str(ROOT))
    import torch

    import envs.scenario
    from envs import CorridorFormationSim

    torch.set_num_threads(args["threads"])
    device = torch.device(args["device"])
    gen = torch.Generator().manual_seed(0)
    sims = {
        safety: CorridorFormationSim(
            num_envs, n, formation, args["corridor"], device, seed=0, safety=safety
        )
        for safety in ("none", "brake")
    }
    pool = 16
    if args["commands"] == "diagonal":
        acts = [torch.full((num_envs, n, 2), 0.8, device=device)] * pool
    else:
        acts = [(2 * torch.rand(num_envs, n, 2, generator=gen) - 1).to(device) for _ in range(pool)]
    masks = [
        torch.rand(num_envs, generator=gen).lt(args["reset_share"]).to(device) for _ in range(pool)
    ]
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    clock = {"i": 0}

    def block(sim, steps: int) -> float:
        """Seconds per step over ``steps`` steps (resets between steps untimed)."""
        total = 0.0
        for _ in range(steps):
            i = clock["i"] = clock["i"] + 1
            if args["reset_share"] > 0:
                sim.reset(masks[i % pool])
            sync()
            t0 = time.perf_counter()
            sim.step(acts[i % pool])
            sync()
            total += time.perf_counter() - t0
        return total / steps

    for sim in sims.values():
        block(sim, args["warmup"])
    times: dict[str, list[float]] = {"none": [], "brake": []}
    for _ in range(args["repeats"]):
        for safety, sim in sims.items():
            times[safety].append(block(sim, args["steps"]))
    plain, brake = (statistics.median(times[k]) for k in ("none", "brake"))
    pairs = statistics.median(b / a for a, b in zip(times["none"], times["brake"], strict=True))
    print(
        f"| {formation} | {n} | {num_envs} | {plain * 1e3:.2f} | {brake * 1e3:.2f} "
        f"| {brake / plain:.2f}x | {pairs:.2f}x |",
        flush=True,
    )
    # Per component: the same blocks with the step's parts wrapped (a few µs of overhead).
    parts: dict[str, dict[str, float]] = {"none": {}, "brake": {}}
    advance = envs.scenario.waypoints.advance
    walls = sims["brake"]._walls
    try:
        for safety, sim in sims.items():
            for label, attr in STEP_PARTS:
                if getattr(sim, attr, None) is not None:
                    setattr(sim, attr, _timed(getattr(sim, attr), parts[safety], label))
        walls.near = _timed(walls.near, parts["brake"], "  of which: near segments")
        steps = {"none": 0, "brake": 0}
        for _ in range(max(1, args["repeats"] // 2)):
            for safety, sim in sims.items():
                envs.scenario.waypoints.advance = _timed(advance, parts[safety], "waypoints")
                t = block(sim, args["steps"])
                parts[safety]["step (total)"] = parts[safety].get("step (total)", 0.0)
                parts[safety]["step (total)"] += t * args["steps"]
                steps[safety] += args["steps"]
    finally:
        envs.scenario.waypoints.advance = advance
        for sim in sims.values():
            for _, attr in STEP_PARTS:
                sim.__dict__.pop(attr, None)
        walls.__dict__.pop("near", None)
    labels = [label for label, _ in STEP_PARTS] + ["waypoints"]
    labels.insert(2, "  of which: near segments")
    for label in [*labels, "step (total)"]:
        cells = []
        for safety in ("none", "brake"):
            v = parts[safety].get(label)
            cells.append("–" if v is None else f"{v / steps[safety] * 1e3:.3f}")
        print(f"|   | {label} | | {cells[0]} | {cells[1]} | | |", flush=True)


def layer_cost(a: argparse.Namespace) -> None:
    import torch

    args = vars(a)
    print(
        f"# braking layer cost  python {platform.python_version()}  torch {torch.__version__}  "
        f"device {a.device}  threads {a.threads}  corridor {a.corridor}  commands {a.commands}  "
        f"reset share {a.reset_share}  steps {a.steps}x{a.repeats} per sim, interleaved "
        f"(median)"
    )
    print(
        "| formation | n_robots | num_envs | step ms, no layer | step ms, with layer "
        "| ratio of medians | median of block ratios |"
    )
    print("|---|---|---|---|---|---|---|")
    ctx = mp.get_context("spawn")
    for team in a.teams:
        formation, n = team.split(":")
        for B in a.num_envs:
            proc = ctx.Process(target=_layer_cost, args=(formation, int(n), B, args))
            proc.start()
            proc.join()


def run(kind: str, num_envs: int, n_robots: int, args: dict) -> tuple[float, float]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_measure, args=(kind, num_envs, n_robots, args, child))
    proc.start()
    result = parent.recv()
    proc.join()
    return result


def interleaved(a: argparse.Namespace) -> None:
    """``--interleaved``: per ``--num-envs`` and ``--n-robots``, the TorchRL env (wedge,
    ``narrowing``) and VMAS ``navigation`` (5 agents) built in this process and stepped in
    turn, one block of ``--steps`` steps each (A, B, A, B, ...), so that both see the same load;
    the medians and the median of the block pairs' ratios."""
    sys.path.insert(0, str(ROOT))
    import torch

    torch.set_num_threads(a.threads)
    args = vars(a)
    print(
        f"# env_throughput --interleaved  python {platform.python_version()}  torch "
        f"{torch.__version__}  device {a.device}  threads {a.threads}  safety {a.safety}  "
        f"{a.repeats} block pairs of {a.steps} steps (medians)"
    )
    print(
        "| n_robots | num_envs | TorchRL env-steps/s | VMAS navigation (5 agents) env-steps/s "
        "| ratio of medians | median of block ratios (range) |"
    )
    print("|---|---|---|---|---|---|")
    for n in a.n_robots:
        for B in a.num_envs:
            ours, theirs = _stepper("env", B, n, args), _stepper("vmas", B, 5, args)
            for step in (ours, theirs):
                for i in range(a.warmup):
                    step(i)
            blocks: dict[str, list[float]] = {"ours": [], "vmas": []}
            for _ in range(a.repeats):
                for name, step in (("ours", ours), ("vmas", theirs)):
                    t0 = time.perf_counter()
                    for i in range(a.steps):
                        step(i)
                    blocks[name].append((time.perf_counter() - t0) / a.steps)
            ratios = sorted(v / o for o, v in zip(blocks["ours"], blocks["vmas"], strict=True))
            o_med, v_med = (statistics.median(blocks[k]) for k in ("ours", "vmas"))
            print(
                f"| {n} | {B} | {B / o_med:,.0f} | {B / v_med:,.0f} | {v_med / o_med:.1f}x | "
                f"{statistics.median(ratios):.1f}x ({ratios[0]:.1f}–{ratios[-1]:.1f}) |",
                flush=True,
            )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--num-envs", type=int, nargs="+", help="default: 1 64 1024 4096 (--layer-cost: 1024)"
    )
    p.add_argument("--n-robots", type=int, nargs="+", default=[5, 9])
    p.add_argument("--steps", type=int, default=50, help="steps per timed block")
    p.add_argument("--repeats", type=int, default=7, help="timed blocks (the median is kept)")
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    p.add_argument("--device", default="cpu")
    p.add_argument("--safety", default="none", choices=["none", "brake"], help="env.safety")
    p.add_argument("--no-vmas", action="store_true", help="skip VMAS even when installed")
    p.add_argument("--layer-cost", action="store_true", help="the braking layer's cost report")
    p.add_argument("--teams", nargs="+", default=["wedge:5", "line:9"], help="formation:n")
    p.add_argument("--corridor", default="random", help="with --layer-cost")
    p.add_argument("--commands", default="diagonal", choices=["diagonal", "random"])
    p.add_argument("--reset-share", type=float, default=0.0, help="with --layer-cost")
    p.add_argument(
        "--interleaved",
        action="store_true",
        help="the TorchRL env against VMAS in one process, blocks in turn",
    )
    a = p.parse_args()
    if a.interleaved:
        a.num_envs = a.num_envs or [1024, 4096]
        interleaved(a)
        return
    if a.layer_cost:
        a.num_envs = a.num_envs or [1024]
        layer_cost(a)
        return
    a.num_envs = a.num_envs or [1, 64, 1024, 4096]
    args = vars(a)
    try:
        import vmas  # noqa: F401

        have_vmas = not a.no_vmas
    except ImportError:
        have_vmas = False

    import torch

    print(
        f"# env_throughput  python {platform.python_version()}  torch {torch.__version__}  "
        f"device {a.device}  threads {a.threads}  safety {a.safety}  "
        f"steps {a.steps}x{a.repeats} (median)"
    )
    print(
        "| n_robots | num_envs | sim env-steps/s | TorchRL env-steps/s | peak MB (TorchRL) "
        "| VMAS navigation (5 agents) env-steps/s | TorchRL / VMAS |"
    )
    print("|---|---|---|---|---|---|---|")
    vmas_cache: dict[int, float] = {}
    for n in a.n_robots:
        for B in a.num_envs:
            sim_fps, _ = run("sim", B, n, args)
            env_fps, env_mem = run("env", B, n, args)
            if have_vmas and B not in vmas_cache:
                vmas_cache[B], _ = run("vmas", B, 5, args)
            v = vmas_cache.get(B)
            v_txt = f"{v:,.0f}" if v else "n/a"
            ratio = f"{env_fps / v:.1f}x" if v else "n/a"
            print(
                f"| {n} | {B} | {sim_fps:,.0f} | {env_fps:,.0f} | {env_mem:,.0f} | {v_txt} "
                f"| {ratio} |",
                flush=True,
            )


if __name__ == "__main__":
    main()

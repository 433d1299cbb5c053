"""Env-steps/s of the raw simulator, of ``CorridorFormationEnv.step`` and of VMAS ``navigation``.

One env-step is one step of one sub-env with all its robots. Each configuration runs in a fresh
subprocess so that its peak memory (RSS growth over the bare interpreter with torch imported,
or CUDA peak allocation) is its own. Times are medians over ``--repeats`` blocks of ``--steps``
steps, after a warm-up, with random actions drawn beforehand.

    python benchmarks/env_throughput.py                      # the full table
    python benchmarks/env_throughput.py --num-envs 1024 --n-robots 5 --repeats 9
    python benchmarks/env_throughput.py --safety brake --no-vmas   # with the braking layer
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


def _measure(kind: str, num_envs: int, n_robots: int, args: dict, out) -> None:
    sys.path.insert(0, str(ROOT))
    import torch

    torch.set_num_threads(args["threads"])
    device = torch.device(args["device"])
    base = _rss_mb()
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


def run(kind: str, num_envs: int, n_robots: int, args: dict) -> tuple[float, float]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_measure, args=(kind, num_envs, n_robots, args, child))
    proc.start()
    result = parent.recv()
    proc.join()
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--n-robots", type=int, nargs="+", default=[5, 9])
    p.add_argument("--steps", type=int, default=50, help="steps per timed block")
    p.add_argument("--repeats", type=int, default=7, help="timed blocks (the median is kept)")
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    p.add_argument("--device", default="cpu")
    p.add_argument("--safety", default="none", choices=["none", "brake"], help="env.safety")
    p.add_argument("--no-vmas", action="store_true", help="skip VMAS even when installed")
    a = p.parse_args()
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

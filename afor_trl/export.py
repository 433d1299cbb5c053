"""Export a trained policy for robots: ONNX (``onnxruntime``, no torch needed) and ``torch.export``.

    python -m afor_trl.export checkpoints/no_layer/afor_wedge_n3-5-7-9_random_s0.pt \
        --out exported/wedge

Writes to ``--out``:

- ``policy.onnx``: ``action = policy(observation, position)``, the deterministic action (the
  mode of the trained Gaussian, squashed into the action bounds) of every robot of a batch of
  teams, with the radius graph inside; the batch and the team size are dynamic;
- ``policy.pt2``: the same program for ``torch.export.load(path).module()(observation,
  position)``;
- ``braking.onnx`` and ``braking.pt2``, for a policy executed with the braking layer (the
  default recipe's): ``command = braking(action, position, velocity, wall_points)``, the
  simulator's layer (:class:`envs.braking.BrakingLayer`, the norm clip to ``v_max`` first)
  over each robot's teammates and the wall points it senses (:class:`ExportedBrakingLayer`);
- ``policy.json``: what goes in and out (shapes, units, frames, each observation feature and
  how to compute it), the limits the simulator applied, the formation templates, the
  communication radius, the control period, and the check below.

Before writing the files are checked on states of real episodes (each of the checkpoint's team
sizes, a test-split random corridor, executed as the policy was tested): the export fails if
any action differs from the TensorDict policy's, or any capped command from the simulator's
layer, by more than ``--tolerance``. ``docs/deployment.md`` shows how a ROS 2 node would call
them.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torchrl.modules import ProbabilisticActor

from afor_trl.checkpoint import load_policy
from afor_trl.config import Config, ConfigError, config_with_overrides, validate
from afor_trl.env import CorridorFormationEnv
from afor_trl.evaluation import formation_template, make_env, refuse_vmas_policy, split_seed
from afor_trl.modules import AFORNetwork, deterministic_action, make_afor_actor_critic
from envs.batched import SELF_PAIR
from envs.braking import BRAKING_ROUNDS
from envs.features import FEATURE_REGISTRY, feature_size
from envs.scenario import ScenarioConfig

__all__ = ["ExportedBrakingLayer", "ExportedPolicy", "export_policy", "main"]


class ExportedPolicy(nn.Module):
    """The deterministic action of a trained actor from plain tensors.

    ``forward(observation [B, n, F], position [B, n, 2]) -> action [B, n, 2]``: the trunk and
    head of the actor (radius graph of ``position`` inside), then the TanhNormal's
    deterministic sample, ``low + (high − low)·(tanh(loc) + 1)/2``.
    """

    def __init__(self, network: AFORNetwork, low: Tensor, high: Tensor) -> None:
        super().__init__()
        self.network = network
        self.register_buffer("low", low.detach().clone())
        self.register_buffer("high", high.detach().clone())

    def forward(self, observation: Tensor, position: Tensor) -> Tensor:
        loc, _ = self.network(observation, position)
        return deterministic_action(loc, self.low, self.high)


def _clip_to_norm(v: Tensor, limit: float) -> Tensor:
    """``v`` ``[..., 2]`` clipped to norm ``limit`` (the simulator's clip of a command)."""
    return v * (v * v).sum(-1, keepdim=True).clamp_min(limit * limit).rsqrt() * limit


class ExportedBrakingLayer(nn.Module):
    """The braking layer of :class:`envs.braking.BrakingLayer` from plain tensors, batch first.

    ``forward(action [B, n, 2], position [B, n, 2], velocity [B, n, 2], wall_points
    [B, n, W, 2]) -> command [B, n, 2]`` (m/s, m, m/s, m; world frame): each action is clipped
    to norm ``v_max`` (as the simulator does before its layer), then capped towards each
    teammate and each of the robot's ``W`` wall points: the nearest point of each wall segment
    of the map (what the simulator uses), or the returns of a scan. Points far away never
    bind, so ``W`` may be padded with distant ones. Robot ``i``'s command depends on its own
    action and wall points and on its teammates' positions and velocities only.

    The same caps and rounds as the simulator's (:meth:`envs.braking.BrakingLayer.dense`),
    always all :data:`envs.braking.BRAKING_ROUNDS` of them (a round with nothing exceeded
    changes nothing).
    """

    def __init__(self, radius: float, margin: float, a_max: float, dt: float, v_max: float):
        super().__init__()
        self.radius, self.margin, self.dt, self.v_max = radius, margin, dt, v_max
        self.decel, self.max_dv = 0.5 * a_max, a_max * dt

    def forward(
        self, action: Tensor, position: Tensor, velocity: Tensor, wall_points: Tensor
    ) -> Tensor:
        a, dt, r = self.decel, self.dt, self.radius
        command = _clip_to_norm(action, self.v_max)
        # [b, i, j]: teammate j of robot i; a robot's pair with itself is pushed out of reach.
        rel = position[:, None, :, :] - position[:, :, None, :]  # p_j − p_i
        index = torch.arange(position.shape[1], device=position.device)
        own = (index[:, None] == index[None, :]).to(position.dtype) * SELF_PAIR
        d = ((rel * rel).sum(-1) + own).sqrt()
        gap = (d - (2 * r + self.margin)).clamp(min=0)
        u = rel / d[..., None]
        away = ((velocity[:, None, :, :] * u).sum(-1) - self.max_dv).clamp(min=0)
        cap = torch.minimum((gap * (0.5 * a)).sqrt(), gap / (2 * dt)) + away
        wall = wall_points - position[:, :, None, :]  # [b, i, w]: to each wall point
        wall_d = (wall * wall).sum(-1).sqrt().clamp(min=1e-9)
        wall_gap = (wall_d - (r + self.margin)).clamp(min=0)
        wall_cap = torch.minimum((wall_gap * (2 * a)).sqrt(), wall_gap / dt)
        dirs = torch.cat([u, wall / wall_d[..., None]], dim=2)  # [b, i, n + W, 2]
        caps = torch.cat([cap, wall_cap], dim=2)
        for _ in range(BRAKING_ROUNDS):
            excess = ((command[:, :, None, :] * dirs).sum(-1) - caps).clamp(min=0)
            worst, k = excess.max(dim=-1)
            along = dirs.gather(2, k[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
            command = command - along * worst[..., None]
        return command


def _network(actor: nn.Module) -> AFORNetwork:
    module = actor.module[0].module
    if not isinstance(module, AFORNetwork):
        raise ConfigError(
            "only actors with their own trunk (model.shared_trunk=false, the default) export"
        )
    return module


@torch.no_grad()
def _episodes(config, actor, n: int, episodes: int) -> tuple[Tensor, Tensor, Tensor]:
    """Observations, positions and the TensorDict policy's actions along ``episodes``
    test-split episodes with ``n`` robots: ``[E·T, n, ·]`` each."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = make_env(config, episodes, split_seed("test", config.seed, 63), n_robots=n)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(config.env.max_steps, actor, break_when_any_done=False)
    agents = rollout["agents"]
    flat = (-1, n)
    return (
        agents["observation"].reshape(*flat, agents["observation"].shape[-1]),
        agents["position"].reshape(*flat, 2),
        agents["action"].reshape(*flat, 2),
    )


@torch.no_grad()
def _braking_states(config, actor, n: int, episodes: int) -> tuple[Tensor, ...]:
    """Along ``episodes`` test-split episodes with ``n`` robots, executed with the layer: the
    actions, positions, velocities and wall points (the nearest point of each wall segment)
    before each step, and the simulator's capped commands, batch first ``[E·T, n, ...]``."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = make_env(config, episodes, split_seed("test", config.seed, 63), n_robots=n)
    sim = env.sim
    states: list[tuple[Tensor, ...]] = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(config.env.max_steps):
            td = actor(td)
            action = td["agents", "action"]
            p, v = sim._p, sim._v  # [2, n, E]
            points = (sim._walls.vectors(p) + p.unsqueeze(1)).permute(3, 2, 1, 0)  # [E, n, S, 2]
            command = sim._brake(sim._command(action), p, v, sim._walls).permute(2, 1, 0)
            states.append((action, sim.pos, sim.vel, points, command))
            _, td = env.step_and_maybe_reset(td)
    return tuple(torch.cat(x).contiguous() for x in zip(*states, strict=True))


def export_policy(
    checkpoint: str | Path,
    out: str | Path,
    *,
    episodes: int = 4,
    tolerance: float = 1e-4,
    onnx: bool | None = None,
) -> dict[str, Any]:
    """Exports the policy of ``checkpoint`` to ``out`` (module docstring); returns the
    description written to ``policy.json``.

    Args:
        checkpoint: a policy file or a training checkpoint.
        out: the folder to write.
        episodes: test-split episodes per team size for the check.
        tolerance: the largest action difference (m/s) the check accepts.
        onnx: write ``policy.onnx`` (needs ``pip install afor_trl[export]``); ``None``: when
            the exporter is installed.

    Raises:
        ConfigError: not a policy, a shared-trunk actor, ONNX asked for but not installed, or
            an export whose actions differ from the policy's.
    """
    state, config, env, actor = _load_actor(checkpoint)
    onnx = _onnx_wanted(onnx)
    bounds = env.full_action_spec[env.action_key].space
    exported = ExportedPolicy(_network(actor), bounds.low[0, 0], bounds.high[0, 0]).eval()

    # Observations of real episodes, per team size: the tracing example and the check's data.
    samples = {n: _episodes(config, actor, n, episodes) for n in config.team_sizes}
    obs, pos, _ = samples[config.team_sizes[0]]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {"pt2": _write_pt2(exported, (obs[:2], pos[:2]), out)}
    if onnx:
        files["onnx"] = _write_onnx(exported, (obs[:2], pos[:2]), out)
    check = {"episodes_per_size": episodes, **_check_against_policy(out, files, samples, tolerance)}
    sim = env.sim.cfg
    if sim.safety == "brake":
        layer = ExportedBrakingLayer(
            sim.radius, sim.safety_margin, sim.a_max, sim.dt, sim.v_max
        ).eval()
        states = {n: _braking_states(config, actor, n, episodes) for n in config.team_sizes}
        example = tuple(x[:2] for x in states[config.team_sizes[0]][:4])
        braking = {"pt2": _write_pt2(layer, example, out, "braking")}
        if onnx:
            braking["onnx"] = _write_onnx(layer, example, out, "braking")
        check["braking"] = _check_braking(out, braking, states, tolerance, sim.v_max)
        files.update({f"braking_{k}": v for k, v in braking.items()})

    description = _description(checkpoint, state, config, env, files, check)
    (out / "policy.json").write_text(json.dumps(description, indent=1))
    return description


def _load_actor(
    checkpoint: str | Path,
) -> tuple[dict[str, Any], Config, CorridorFormationEnv, ProbabilisticActor]:
    """The policy file's state, its config as executed on the CPU, a one-sub-env env of it
    and its actor, in eval mode."""
    state = load_policy(checkpoint, "cpu")
    config = validate(config_with_overrides(state["config"], ["device=cpu"])).executed()
    refuse_vmas_policy(config, checkpoint)
    env = make_env(config, 1, 0)
    actor, _ = make_afor_actor_critic(env, **dataclasses.asdict(config.model))
    actor.load_state_dict(state["actor"])
    actor.eval()
    return state, config, env, actor


def _onnx_wanted(onnx: bool | None) -> bool:
    """Whether to write ``policy.onnx``: as asked, or (``None``) when the exporter is
    installed; refuses a request it cannot meet."""
    has_onnx = all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "onnxruntime"))
    if onnx and not has_onnx:
        raise ConfigError(
            "ONNX export needs onnx, onnxscript and onnxruntime: pip install -e '.[export]'"
        )
    return has_onnx if onnx is None else onnx


# The programs written, by name: their inputs and output (braking: ExportedBrakingLayer).
_PROGRAMS = {
    "policy": (("observation", "position"), "action"),
    "braking": (("action", "position", "velocity", "wall_points"), "command"),
}


def _dynamic_shapes(name: str) -> dict[str, dict[int, torch.export.Dim]]:
    """The batch of teams and the team size, dynamic in every input (and the number of wall
    points in the braking layer's)."""
    batch = torch.export.Dim("batch", min=1, max=1 << 20)
    team = torch.export.Dim("n_robots", min=2, max=64)
    shapes = {k: {0: batch, 1: team} for k in _PROGRAMS[name][0]}
    if name == "braking":
        shapes["wall_points"][2] = torch.export.Dim("wall_points", min=1, max=1 << 16)
    return shapes


def _write_pt2(
    exported: nn.Module, example: tuple[Tensor, ...], out: Path, name: str = "policy"
) -> str:
    """``<name>.pt2``: ``exported`` traced by ``torch.export`` on ``example`` (the inputs of
    :data:`_PROGRAMS`, batch first); returns the file's name."""
    program = torch.export.export(exported, example, dynamic_shapes=_dynamic_shapes(name))
    torch.export.save(program, out / f"{name}.pt2")
    return f"{name}.pt2"


def _write_onnx(
    exported: nn.Module, example: tuple[Tensor, ...], out: Path, name: str = "policy"
) -> str:
    """``<name>.onnx``: ``exported`` through torch's dynamo ONNX exporter, traced on
    ``example``; returns the file's name."""
    inputs, output = _PROGRAMS[name]
    onnx_program = torch.onnx.export(
        exported,
        example,
        dynamo=True,
        input_names=list(inputs),
        output_names=[output],
        dynamic_shapes=_dynamic_shapes(name),
    )
    onnx_program.save(str(out / f"{name}.onnx"))
    return f"{name}.onnx"


def _loaded_programs(out: Path, files: dict[str, str], name: str) -> dict[str, Any]:
    """The written programs of ``name`` (:data:`_PROGRAMS`), loaded back from ``files``
    (``pt2``, and ``onnx`` when written), each a callable from input tensors to an output
    tensor."""
    loaded = torch.export.load(out / files["pt2"]).module()

    def pt2(*inputs: Tensor) -> Tensor:
        with torch.no_grad():
            return loaded(*inputs)

    run: dict[str, Any] = {"pt2": pt2}
    if "onnx" in files:
        import onnxruntime

        session = onnxruntime.InferenceSession(str(out / files["onnx"]))
        names = _PROGRAMS[name][0]

        def onnx(*inputs: Tensor) -> Tensor:
            feed = {k: x.numpy() for k, x in zip(names, inputs, strict=True)}
            return torch.from_numpy(session.run(None, feed)[0])

        run["onnx"] = onnx
    return run


def _check_braking(
    out: Path,
    files: dict[str, str],
    states: dict[int, tuple[Tensor, ...]],
    tolerance: float,
    v_max: float,
) -> dict[str, Any]:
    """The written braking programs against the simulator's layer on ``states`` (per team
    size, :func:`_braking_states`): ``max_abs_diff`` per size and program (m/s), the team
    states, and the robot commands of those states and how many the layer changed (beyond the
    clip to ``v_max``).

    Raises:
        ConfigError: a command differs by more than ``tolerance``.
    """
    check: dict[str, Any] = {"max_abs_diff": {}, "samples": 0}
    check |= {"robot_commands": 0, "robot_commands_capped": 0}
    run = _loaded_programs(out, files, "braking")
    for n, (*inputs, want) in states.items():
        diffs = {k: float((program(*inputs) - want).abs().max()) for k, program in run.items()}
        check["max_abs_diff"][str(n)] = diffs
        check["robot_commands"] += want.shape[0] * want.shape[1]
        capped = (want - _clip_to_norm(inputs[0], v_max)).abs().amax(-1).gt(1e-6)
        check["robot_commands_capped"] += int(capped.sum())
        worst = max(diffs.values())
        if not worst <= tolerance:
            raise ConfigError(
                f"the exported braking layer differs from the simulator's by {worst:.2e} m/s "
                f"with {n} robots (tolerance {tolerance:g}); nothing is usable in {out}"
            )
        check["samples"] += len(want)
    return check


def _check_against_policy(
    out: Path,
    files: dict[str, str],
    samples: dict[int, tuple[Tensor, Tensor, Tensor]],
    tolerance: float,
) -> dict[str, Any]:
    """Every written artefact against the TensorDict policy's actions of ``samples`` (per team
    size: observations, positions, actions ``[E·T, n, ·]``).

    Returns:
        the team sizes, ``max_abs_diff`` per size and artefact (m/s), and ``samples``, the
        team states checked.

    Raises:
        ConfigError: an action differs by more than ``tolerance``.
    """
    check = {"team_sizes": list(samples), "max_abs_diff": {}}
    run = _loaded_programs(out, files, "policy")
    for n, (o, p, a) in samples.items():
        diffs = {k: float((program(o, p) - a).abs().max()) for k, program in run.items()}
        check["max_abs_diff"][str(n)] = diffs
        worst = max(diffs.values())
        if not worst <= tolerance:
            raise ConfigError(
                f"the exported policy differs from the TensorDict policy by {worst:.2e} m/s "
                f"with {n} robots (tolerance {tolerance:g}); nothing is usable in {out}"
            )
    check["samples"] = sum(len(s[0]) for s in samples.values())
    return check


def _description(
    checkpoint: str | Path,
    state: dict[str, Any],
    config: Config,
    env: CorridorFormationEnv,
    files: dict[str, str],
    check: dict[str, Any],
) -> dict[str, Any]:
    """What ``policy.json`` says: the files, their interface, frames, limits, the robot and
    sensor constants, the formation templates, where the policy comes from, and the check."""
    sim = env.sim.cfg
    observation_dim = env.observation_spec["agents", "observation"].shape[-1]
    interface = _interface(config, int(observation_dim))
    if "braking_pt2" in files:
        interface["braking"] = _braking_interface()
    return {
        "files": files,
        "interface": interface,
        "coordinate_frames": {
            "world": "the corridor map's frame (x, y in m); the corridor runs along the centreline "
            "from its first point to its last",
            "team": "the formation template's frame: travel along +y, x to the right",
        },
        "limits": _limits(sim, env.full_action_spec[env.action_key].space),
        "control_period_s": sim.dt,
        "robot_radius_m": sim.radius,
        "ray_range_m": sim.ray_range,
        "comm_radius_m": config.model.comm_radius,
        "formation": {
            name: {str(n): formation_template(config, name, n).tolist() for n in config.team_sizes}
            for name in config.formation.names
        },
        "team_sizes_trained": list(config.team_sizes),
        "method": config.algo.name,
        "aggregation": config.model.aggregation,
        "checkpoint": str(checkpoint),
        "iteration": state["iteration"],
        "frames": state["frames"],
        "torch": torch.__version__,
        "check": check,
        "config": state["config"],
    }


def _interface(config: Config, observation_dim: int) -> dict[str, Any]:
    """``policy.json``'s inputs and outputs: shapes, units, frames, each observation
    feature."""
    features = []
    for name in config.env.features:
        feature = FEATURE_REGISTRY[name]
        features.append(
            {
                "name": name,
                "size": feature_size(name, config.env.n_rays),
                "units": feature.units,
                "frame": feature.frame,
                "meaning": feature.description,
            }
        )
    return {
        "inputs": {
            "observation": {
                "shape": ["batch", "n_robots", observation_dim],
                "dtype": "float32",
                "features": features,
                "note": "features concatenated in this order, per robot",
            },
            "position": {
                "shape": ["batch", "n_robots", 2],
                "dtype": "float32",
                "units": "m",
                "frame": "world",
                "note": "for the radius graph only: robots within comm_radius exchange messages",
            },
        },
        "outputs": {
            "action": {
                "shape": ["batch", "n_robots", 2],
                "dtype": "float32",
                "units": "m/s",
                "frame": "world",
                "meaning": "commanded velocity [v_x, v_y] of each robot",
            }
        },
    }


def _braking_interface() -> dict[str, Any]:
    """``policy.json``'s inputs and output of ``braking.onnx`` / ``braking.pt2``."""
    team = ["batch", "n_robots", 2]
    return {
        "inputs": {
            "action": {"shape": team, "units": "m/s", "frame": "world", "note": "the policy's"},
            "position": {"shape": team, "units": "m", "frame": "world"},
            "velocity": {
                "shape": team,
                "units": "m/s",
                "frame": "world",
                "note": "each robot's measured velocity (the teammates' enter the caps)",
            },
            "wall_points": {
                "shape": ["batch", "n_robots", "wall_points", 2],
                "units": "m",
                "frame": "world",
                "note": "per robot, points on the walls: the nearest point of each wall "
                "segment of the map (as in training), or a scan's returns; pad with far points",
            },
        },
        "outputs": {
            "command": {
                "shape": team,
                "units": "m/s",
                "frame": "world",
                "meaning": "the action clipped to norm v_max, its speed towards each teammate "
                "and wall point capped so that the robot can still stop (envs.braking)",
            }
        },
        "dtype": "float32",
    }


def _limits(sim: ScenarioConfig, bounds: Any) -> dict[str, Any]:
    """``policy.json``'s limits: what the simulator applied between the policy's command and
    the robot (``bounds``: the action spec's box)."""
    return {
        "action_per_axis": [bounds.low.min().item(), bounds.high.max().item()],
        "v_max": sim.v_max,
        "a_max": sim.a_max,
        "note": "the simulator clips each command to norm v_max and its change per step to "
        "a_max·dt; a robot controller should do the same",
        "safety": sim.safety,
        "safety_margin_m": sim.safety_margin,
        "safety_note": "brake: the policy was selected and tested with the braking layer "
        "between its command and the robot "
        "(envs.braking.BrakingLayer: the speed towards each teammate "
        "and wall capped so that the robot can still stop, at a_max/2, margin "
        "safety_margin_m); run the same layer on the robot: braking.onnx / braking.pt2 "
        "(interface.braking). none: no layer",
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="a policy file of checkpoints/ or a training checkpoint")
    p.add_argument("--out", type=Path, help="default: <checkpoint>_export/ beside the file")
    p.add_argument("--episodes", type=int, default=4, help="per team size, for the check")
    p.add_argument("--tolerance", type=float, default=1e-4, help="m/s")
    p.add_argument("--no-onnx", action="store_true", help="write policy.pt2 only")
    args = p.parse_args(argv)
    source = Path(args.checkpoint)
    if not source.is_file():
        p.error(f"{source}: no such checkpoint")
    if args.episodes < 1 or not args.tolerance > 0:
        p.error("--episodes must be >= 1 and --tolerance > 0")
    out = args.out or source.with_name(f"{source.stem}_export")
    torch.set_num_threads(1)
    try:
        description = export_policy(
            source,
            out,
            episodes=args.episodes,
            tolerance=args.tolerance,
            onnx=False if args.no_onnx else None,
        )
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    check = description["check"]
    worst = max(max(d.values()) for d in check["max_abs_diff"].values())
    braking = ""
    if "braking" in check:
        layer = max(max(d.values()) for d in check["braking"]["max_abs_diff"].values())
        braking = f", braking layer max |Δcommand| {layer:.1e} m/s"
    print(
        f"wrote {', '.join(description['files'].values())} and policy.json to {out}: "
        f"{check['samples']} team states checked, max |Δaction| {worst:.1e} m/s{braking}"
    )


if __name__ == "__main__":
    main()

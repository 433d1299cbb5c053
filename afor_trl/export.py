"""Export a trained policy for robots: ONNX (``onnxruntime``, no torch needed) and ``torch.export``.

    python -m afor_trl.export checkpoints/no_layer/afor_wedge_n3-5-7-9_random_s0.pt \
        --out exported/wedge

Writes to ``--out``:

- ``policy.onnx``: ``action = policy(observation, position)``, the deterministic action (the
  mode of the trained Gaussian, squashed into the action bounds) of every robot of a batch of
  teams, with the radius graph inside; the batch and the team size are dynamic;
- ``policy.pt2``: the same program for ``torch.export.load(path).module()(observation,
  position)``;
- ``policy.json``: what goes in and out (shapes, units, frames, each observation feature and
  how to compute it), the limits the simulator applied, the formation templates, the
  communication radius, the control period, and the check below.

Before writing the files are checked against the TensorDict policy on observations of real
episodes (each of the checkpoint's team sizes, a test-split random corridor): the export
fails if any action differs by more than ``--tolerance``. ``docs/deployment.md`` shows how a
ROS 2 node would call it.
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
from afor_trl.evaluation import formation_template, make_env, split_seed
from afor_trl.modules import AFORNetwork, deterministic_action, make_afor_actor_critic
from envs.features import FEATURE_REGISTRY, feature_size
from envs.scenario import ScenarioConfig

__all__ = ["ExportedPolicy", "export_policy", "main"]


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


def _dynamic_shapes() -> dict[str, dict[int, torch.export.Dim]]:
    """The batch of teams and the team size, dynamic in both inputs."""
    batch = torch.export.Dim("batch", min=1, max=1 << 20)
    team = torch.export.Dim("n_robots", min=2, max=64)
    return {"observation": {0: batch, 1: team}, "position": {0: batch, 1: team}}


def _write_pt2(exported: ExportedPolicy, example: tuple[Tensor, Tensor], out: Path) -> str:
    """``policy.pt2``: ``exported`` traced by ``torch.export`` on ``example`` (observation
    ``[B, n, F]``, position ``[B, n, 2]``); returns the file's name."""
    program = torch.export.export(exported, example, dynamic_shapes=_dynamic_shapes())
    torch.export.save(program, out / "policy.pt2")
    return "policy.pt2"


def _write_onnx(exported: ExportedPolicy, example: tuple[Tensor, Tensor], out: Path) -> str:
    """``policy.onnx``: ``exported`` through torch's dynamo ONNX exporter, traced on
    ``example``; returns the file's name."""
    onnx_program = torch.onnx.export(
        exported,
        example,
        dynamo=True,
        input_names=["observation", "position"],
        output_names=["action"],
        dynamic_shapes=_dynamic_shapes(),
    )
    onnx_program.save(str(out / "policy.onnx"))
    return "policy.onnx"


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
    loaded = torch.export.load(out / files["pt2"]).module()
    session = None
    if "onnx" in files:
        import onnxruntime

        session = onnxruntime.InferenceSession(str(out / files["onnx"]))
    for n, (o, p, a) in samples.items():
        with torch.no_grad():
            diffs = {"pt2": (loaded(o, p) - a).abs().max().item()}
        if session is not None:
            got = session.run(None, {"observation": o.numpy(), "position": p.numpy()})[0]
            diffs["onnx"] = float(abs(got - a.numpy()).max())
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
    return {
        "files": files,
        "interface": _interface(config, int(observation_dim)),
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
        "safety_margin_m); run the same layer on the robot. none: no layer",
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
    worst = max(max(d.values()) for d in description["check"]["max_abs_diff"].values())
    print(
        f"wrote {', '.join(description['files'].values())} and policy.json to {out}: "
        f"{description['check']['samples']} team states checked, max |Δaction| {worst:.1e} m/s"
    )


if __name__ == "__main__":
    main()

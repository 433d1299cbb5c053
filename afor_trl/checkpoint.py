"""Training checkpoints: everything a run needs to continue as if it had never stopped.

A checkpoint is a plain dict of tensors, numbers and strings (``torch.load(...,
weights_only=True)`` reads it): the modules, the optimiser and LR scheduler, the iteration and
frame counts, the global torch RNG state, the replay buffer's sampler, the metrics history, the
resolved config, and the state of the training env in the middle of its episodes, i.e. the
simulator's tensors and generator and the collector's next-step TensorDict. It is written to a
temporary file and moved into place with ``os.replace``, so a crash while writing leaves the
previous checkpoint intact.
"""

from __future__ import annotations

import os
import pickle
import struct
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import ReplayBuffer

from afor_trl.config import ConfigError, stored_config_defaults
from afor_trl.env import CorridorFormationEnv
from afor_trl.metrics import SuccessTracker

__all__ = [
    "BEST_CHECKPOINT_NAME",
    "CHECKPOINT_NAME",
    "capture_training_state",
    "check_compatible",
    "load_checkpoint",
    "load_policy",
    "policy_of",
    "restore_training_state",
    "save_checkpoint",
]

CHECKPOINT_NAME = "checkpoint.pt"
# The state at the evaluation that ranks best so far (afor_trl.selection, train.selection).
BEST_CHECKPOINT_NAME = "best_checkpoint.pt"
# 2: actor and critic with separate trunks are one module each (afor_trl.modules.AFORNetwork);
# their format-1 state dicts, of a TensorDictSequential (trunk, head), load into it as well.
# 3: the per-task entries (simulator, carrier, sampler, success tracker) are lists, one per
# formation × team-size task; formats 1 and 2 hold one task's, read as a list of one.
FORMAT_VERSION = 3
READABLE_FORMAT_VERSIONS = (1, 2, 3)
# Keys that may differ between a checkpoint's run and the run resuming it: they change neither
# the data nor the updates (another device continues the run, though not bit for bit).
RESUME_MAY_DIFFER = (
    "resume",
    "logger",
    "logger_options.project",
    "logger_options.name",
    "logger_options.offline",
    "logger_options.tracking_uri",
    "device",
    "threads",
    "train.test_episodes",
    "train.test_team_sizes",
    "train.eval_every",
    "train.eval_episodes",
    "train.checkpoint_every",
)

# -------------------------------------------------------------------------------------------
# whole training state


def _listed(value: Any) -> list[Any]:
    return list(value) if isinstance(value, list | tuple) else [value]


def capture_training_state(
    *,
    config: dict[str, Any],
    iteration: int,
    frames: int,
    actor: nn.Module,
    critic: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    env: CorridorFormationEnv | Sequence[CorridorFormationEnv],
    collector: Collector | Sequence[Collector],
    replay_buffer: ReplayBuffer | Sequence[ReplayBuffer],
    tracker: SuccessTracker | Sequence[SuccessTracker],
    history: list[dict[str, float]],
) -> dict[str, Any]:
    """The training state at the end of an iteration, for :func:`save_checkpoint` (it holds
    references to live tensors: save it before training goes on). ``env``, ``collector``,
    ``replay_buffer`` and ``tracker`` are one per training task (a run over several
    formations or team sizes has one of each per task), or a single one."""
    envs, collectors = _listed(env), _listed(collector)
    state = {
        "format_version": FORMAT_VERSION,
        "config": config,
        "observation_dim": envs[0].observation_spec["agents", "observation"].shape[-1],
        "iteration": iteration,
        "frames": frames,
        "actor": actor.state_dict(),
        "critic": critic.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "simulator": [e.sim.state_dict() for e in envs],
        # The observation the policy acts on next. TorchRL keeps it in the collector's private
        # carrier and does not serialise it ("runtime env state is not serialisable").
        "carrier": [c._carrier.to_dict() for c in collectors],
        # Its next permutation, which SamplerWithoutReplacement draws as soon as it runs out;
        # the stored frames themselves are replaced by the next batch.
        "sampler": [rb.sampler.state_dict() for rb in _listed(replay_buffer)],
        "success_tracker": [t.collided for t in _listed(tracker)],
        "rng": {"torch": torch.get_rng_state()},
        "history": history,
    }
    if envs[0].device.type == "cuda":
        state["rng"]["cuda"] = torch.cuda.get_rng_state(envs[0].device)
    return state


def restore_training_state(
    state: dict[str, Any],
    *,
    actor: nn.Module,
    critic: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    env: CorridorFormationEnv | Sequence[CorridorFormationEnv],
    collector: Collector | Sequence[Collector],
    replay_buffer: ReplayBuffer | Sequence[ReplayBuffer],
    tracker: SuccessTracker | Sequence[SuccessTracker],
) -> None:
    """Loads ``state`` into freshly built training objects (one per task, as captured). Call
    it last before the loop: the RNG state it restores must not be consumed by anything built
    afterwards."""
    envs, collectors = _listed(env), _listed(collector)
    buffers, trackers = _listed(replay_buffer), _listed(tracker)
    # Format 1 and 2 checkpoints hold one task's entries, not lists.
    per_task = {
        k: _listed(state[k]) for k in ("simulator", "carrier", "sampler", "success_tracker")
    }
    if any(len(v) != len(envs) for v in per_task.values()):
        raise ConfigError(
            f"the checkpoint holds {len(per_task['simulator'])} training tasks, this run "
            f"{len(envs)}"
        )
    actor.load_state_dict(state["actor"])
    critic.load_state_dict(state["critic"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    for k, e in enumerate(envs):
        e.sim.load_state_dict(per_task["simulator"][k])
        carrier = collectors[k]._carrier
        carrier.update(TensorDict(per_task["carrier"][k], batch_size=carrier.batch_size))
        buffers[k].sampler.load_state_dict(per_task["sampler"][k])
        trackers[k].collided = per_task["success_tracker"][k].clone()
    torch.set_rng_state(state["rng"]["torch"].cpu())
    if "cuda" in state["rng"] and envs[0].device.type == "cuda":
        torch.cuda.set_rng_state(state["rng"]["cuda"].cpu(), envs[0].device)


# -------------------------------------------------------------------------------------------
# files


def save_checkpoint(state: dict[str, Any], path: str | Path) -> None:
    """Writes ``state`` to ``path`` atomically (temporary file, then ``os.replace``)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


POLICY_KEYS = ("config", "observation_dim", "iteration", "frames", "actor", "critic")


def policy_of(best: dict[str, Any], last: dict[str, Any] | None = None) -> dict[str, Any]:
    """The policy of a checkpoint alone, for sharing (``checkpoints/``): its config, actor and
    critic, iteration and frames, without optimiser, simulator or collector state (a fifth of
    the size; it cannot resume training). ``last``, the run's final checkpoint, adds the run's
    whole metrics history and frame count (``run_history``, ``run_frames``)."""
    policy = {"format_version": FORMAT_VERSION, "kind": "policy"}
    policy.update({k: best[k] for k in POLICY_KEYS})
    if last is not None:
        policy["run_history"] = last["history"]
        policy["run_frames"] = last["frames"]
    return policy


def load_policy(
    path: str | Path, device: torch.device | str = "cpu", key: str = "checkpoint"
) -> dict[str, Any]:
    """A policy file of :func:`policy_of` or any training checkpoint, as a dict holding at
    least :data:`POLICY_KEYS`.

    Args:
        path: the file.
        device: where its tensors go.
        key: the option that named ``path``, for the messages (``checkpoint=...``, the key of
            ``afor_trl.evaluate`` and ``afor_trl.experiments``).

    Raises:
        ConfigError: ``path`` is neither, in one line that says what it is not.
    """
    state = load_checkpoint(path, device, key=key)
    missing = [k for k in POLICY_KEYS if k not in state]
    if missing:
        raise ConfigError(
            f"{key}={str(path)!r} holds no policy: an afor_trl checkpoint without {missing}"
        )
    return state


# torch.save's two layouts: a zip archive with <name>/data.pkl, or (before torch 1.6, and with
# _use_new_zipfile_serialization=False) a pickle stream that opens with this magic number.
_LEGACY_TORCH_MAGIC = pickle.dumps(torch.serialization.MAGIC_NUMBER, protocol=2)


def _is_torch_file(path: Path) -> bool:
    """Whether ``path`` is laid out as ``torch.save`` writes, whatever it holds."""
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            return any(name.endswith("/data.pkl") for name in archive.namelist())
    with open(path, "rb") as file:
        return file.read(len(_LEGACY_TORCH_MAGIC)) == _LEGACY_TORCH_MAGIC


def load_checkpoint(
    path: str | Path, device: torch.device | str, key: str = "resume"
) -> dict[str, Any]:
    """Reads a checkpoint written by :func:`save_checkpoint`, tensors moved to ``device``.

    The file is read with ``torch.load(..., weights_only=True)``: tensors, numbers, strings
    and plain containers only, so that loading a file never runs code from it.

    Args:
        path: the file.
        device: where its tensors go.
        key: the option that named ``path``, for the messages (``resume=...``, the key of
            ``afor_trl.train``).

    Raises:
        ConfigError: ``path`` is not a checkpoint of a format this version reads; the message
            says in one line what it is instead.
    """
    path = Path(path)

    def refuse(reason: str) -> ConfigError:
        return ConfigError(f"{key}={str(path)!r} is not a readable checkpoint: {reason}")

    if not _is_torch_file(path):
        raise refuse("not a torch checkpoint file")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError:  # torch's weights_only refusal (its text: how to override)
        raise refuse(
            "a torch file that holds objects other than tensors and plain containers, refused: "
            "a checkpoint must never run code on load"
        ) from None
    except (RuntimeError, EOFError, ValueError, KeyError, struct.error) as err:
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise refuse(f"a damaged torch file ({first_line})") from None
    if not isinstance(state, dict):
        raise refuse(
            f"a torch file, but not an afor_trl checkpoint: it holds a {type(state).__name__}"
        )
    if "format_version" not in state:
        raise refuse("a torch file, but not an afor_trl checkpoint: no 'format_version' entry")
    version = state["format_version"]
    if version not in READABLE_FORMAT_VERSIONS:
        raise refuse(
            f"an afor_trl checkpoint of format_version {version!r}, which this version does not "
            f"read (it reads {', '.join(map(str, READABLE_FORMAT_VERSIONS))})"
        )
    return state


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def check_compatible(
    state: dict[str, Any], config: dict[str, Any], observation_dim: int, path: str | Path
) -> None:
    """Refuses to resume from a checkpoint of a different run.

    Args:
        state: the checkpoint.
        config: this run's resolved config, as a plain dict.
        observation_dim: this run's observation size per robot.
        path: the checkpoint's path, for the message.

    Raises:
        ConfigError: naming every key whose value differs (``n_robots: checkpoint 7, this run
            5``), other than those in ``RESUME_MAY_DIFFER``, and a different observation size.
    """
    saved, ours = _flatten(state["config"]), _flatten(config)
    # A key added after the checkpoint was written counts as its default (the behaviour the
    # checkpoint's version had), so that older runs resume where nothing they used changed.
    defaults = _flatten(stored_config_defaults())
    for key in ours.keys() - saved.keys():
        if key in defaults:
            saved[key] = defaults[key]
    differ = [
        f"{key}: checkpoint {saved.get(key, '<absent>')!r}, this run {ours.get(key, '<absent>')!r}"
        for key in sorted(saved.keys() | ours.keys())
        if key not in RESUME_MAY_DIFFER and saved.get(key) != ours.get(key)
    ]
    if state["observation_dim"] != observation_dim:
        differ.append(
            f"observation size: checkpoint {state['observation_dim']}, this run {observation_dim}"
        )
    if differ:
        # Each differing key as an override that gives this run the checkpoint's value (also
        # the defaults that changed since it was written, which no overrides.yaml holds).
        fixes = " ".join(
            f"{key}={_override_value(saved[key])}"
            for key in sorted(saved.keys() | ours.keys())
            if key in saved and key not in RESUME_MAY_DIFFER and saved.get(key) != ours.get(key)
        )
        raise ConfigError(
            f"cannot resume from {path}: it was trained with a different setup; "
            "pass the run's own overrides (its .hydra/overrides.yaml"
            + (f", here: {fixes}" if fixes else "")
            + "). Differences: "
            + "; ".join(differ)
        )


def _override_value(value: Any) -> str:
    """``value`` as Hydra's command line writes it (``null``, ``[3,5]``, ``0.1``)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list | tuple):
        return "[" + ",".join(_override_value(v) for v in value) + "]"
    return str(value)

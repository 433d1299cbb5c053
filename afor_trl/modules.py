"""AFOR policy and value modules for any TorchRL multi-agent environment.

The AFOR hierarchy (paper §III-B, docs/definitions.md §5), per robot ``i`` of a team of ``n``:

- upper level: ``z_i = MLP(s_i)`` (four linear layers, each followed by ReLU), then one round of
  message passing over the radius graph of the robot positions,
  ``h_i = W z_i + Σ_{j∈N(i)} W (z_j − z_i)``;
- lower level: ``a_i ~ φ(h_i)``, two linear layers with a ReLU between them that give the loc and
  scale of a Gaussian squashed into the action bounds;
- a critic ``V(h_i)`` on the same kind of embedding, either on its own trunk or sharing the
  actor's.

Every tensor follows TorchRL's multi-agent convention: a group sub-TensorDict (``"agents"``)
whose entries are shaped ``[*batch, n_agents, F]``. The modules are vmap-safe (TorchRL's GAE runs
the critic under :func:`torch.vmap`): no data-dependent Python branches, no ``.item()``, no
in-place writes to inputs. Nothing depends on the team size, so a policy trained with ``n``
robots runs on any other ``n``.

The actor is a :class:`~torchrl.modules.ProbabilisticActor`: :class:`AFORTrunk` → ``φ`` →
:class:`~tensordict.nn.NormalParamExtractor` → :class:`~torchrl.modules.TanhNormal` with the
bounds of the action spec. The tanh squashing keeps every sample inside the bounds with the exact
log-probability (its Jacobian is accounted for), where clipping a Normal would bias the PPO ratio
at the bounds; it is also what TorchRL's multi-agent MAPPO uses. ``TanhNormal`` has no
closed-form entropy, so :class:`~torchrl.objectives.ClipPPOLoss` estimates it by sampling.
``return_log_prob=True`` writes the log-probability that PPO needs next to the action. The critic
runs a trunk and a value head (two linear layers, ReLU between) and writes one value per robot,
``(*group, "state_value")`` shaped ``[*batch, n, 1]``.

With separate trunks (the default) each network is one module: the actor's first module is a
:class:`~tensordict.nn.TensorDictModule` of an :class:`AFORNetwork` (trunk, then ``φ``), and the
critic a :class:`~torchrl.modules.ValueOperator` of another (trunk, then the value head). With
``shared_trunk=True`` each is a :class:`~tensordict.nn.TensorDictSequential` of one trunk
:class:`~tensordict.nn.TensorDictModule`, which writes the embedding, and a head that reads it.
Actor and critic then hold the *same* trunk module (as :class:`~torchrl.modules.ActorValueOperator`
does): its parameters exist once, ``ClipPPOLoss(actor, critic)`` lists them once in
``loss.parameters()`` and, by default, trains them on the policy and the value loss together (the
paper's "one PPO loss"); ``ClipPPOLoss(..., separate_losses=True)`` trains them on the policy loss
only. Given this pair, the loss still runs the trunk twice per minibatch (once in each network);
:func:`single_pass_loss_networks` gives the pair that runs it once.

Values, rewards and dones are per robot, so GAE and the loss need the group's keys, as in
TorchRL's multi-agent MAPPO (expand the root done flags to ``[*batch, n, 1]`` first)::

    loss.set_keys(reward=("agents", "reward"), value=("agents", "state_value"),
                  done=("agents", "done"), terminated=("agents", "terminated"))

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl.data import Bounded, Composite, Unbounded
    >>> specs = Composite(
    ...     agents=Composite(
    ...         observation=Unbounded((3, 6)),
    ...         action=Bounded(-1.0, 1.0, (3, 2)),
    ...         shape=(3,),
    ...     )
    ... )
    >>> actor, critic = make_afor_actor_critic(
    ...     specs, comm_radius=1.0, position_slice=slice(0, 2), shared_trunk=True
    ... )
    >>> td = TensorDict({"agents": {"observation": torch.randn(4, 3, 6)}}, batch_size=[4])
    >>> td = critic(actor(td))
    >>> td["agents", "action"].shape, td["agents", "state_value"].shape
    (torch.Size([4, 3, 2]), torch.Size([4, 3, 1]))
    >>> bool(td["agents", "action"].abs().max() <= 1.0)
    True

    With an env, ``make_afor_actor_critic(env, comm_radius=1.0)`` reads the same entries
    from ``env.full_observation_spec_unbatched`` and ``env.full_action_spec_unbatched``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

# The message-passing layer has a module of its own; its public names are importable from here.
from afor_trl.message_passing import (
    AGGREGATIONS,
    DEFAULT_MESSAGE_CELLS,
    AFORMessagePassing,
    radius_graph,
)

__all__ = [
    "AGGREGATIONS",
    "AFORMessagePassing",
    "AFORNetwork",
    "AFORTrunk",
    "DeterministicActor",
    "deterministic_action",
    "make_afor_actor_critic",
    "radius_graph",
    "shared_trunk_of",
    "single_pass_loss_networks",
]

# The paper gives no layer widths (they are in its unpublished supplement).
DEFAULT_ENCODER_CELLS = (128, 128, 128)
DEFAULT_LATENT_DIM = 128
DEFAULT_HEAD_CELLS = 128
POSITION_DIM = 2


def deterministic_action(loc: Tensor, low: Tensor, high: Tensor) -> Tensor:
    """The deterministic action of the actors' TanhNormal (TorchRL's ``deterministic_sample``
    under ``ExplorationType.DETERMINISTIC``): ``low + (high − low)·(tanh(loc) + 1)/2``."""
    return low + (high - low) * (torch.tanh(loc) + 1) / 2


class DeterministicActor:
    """A :class:`~torchrl.modules.ProbabilisticActor`'s deterministic action (what it writes
    under ``ExplorationType.DETERMINISTIC``) without building its distribution at every call.

    ``DeterministicActor(actor)(td)`` computes the distribution's location and writes the
    action: the location through the distribution's own transforms, as
    :class:`~torchrl.modules.TanhNormal`'s ``deterministic_sample`` computes it (the root
    Normal's mean is its location). Where the actor is one
    :class:`~tensordict.nn.TensorDictModule` before its distribution (the default actor), its
    network is called on the input tensors directly; otherwise ``actor.get_dist_params`` runs.
    It writes the action only, no log-probability. Its first call checks this against the
    actor's own output, bit for bit; where the two differ, or the distribution is not a
    TanhNormal of plain location, every call runs the actor itself. The TensorDict module and
    the TanhNormal are 40 % of a deterministic call of the default actor on an evaluation
    batch (600 sub-envs of 5 robots: 5.2 against 3.2 ms, one thread).
    """

    def __init__(self, actor: nn.Module) -> None:
        self.actor = actor
        self._mode: str | None = None  # "direct", "params" or "actor", by the first call
        self._transforms: list = []

    @classmethod
    def wrap(cls, policy):
        """``policy`` as a :class:`DeterministicActor` when it is a probabilistic actor (a
        ``get_dist_params`` and a distribution module last), else ``policy`` itself."""
        if isinstance(policy, cls) or not hasattr(policy, "get_dist_params"):
            return policy
        head = policy.module[-1] if hasattr(policy, "module") else None
        if getattr(head, "distribution_class", None) is None:
            return policy
        return cls(policy)

    def __call__(self, td):
        if self._mode is None:
            return self._first(td)
        if self._mode == "actor":
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                return self.actor(td)
        td.set(self._action_key, self._action(self._loc(td, self._mode)))
        return td

    def _loc(self, td, mode: str) -> Tensor:
        if mode == "direct":
            net = self.actor.module[0]
            out = net.module(*(td.get(key) for key in net.in_keys))
            return out[self._loc_index]
        return self.actor.get_dist_params(td).get(self._loc_key)

    def _action(self, loc: Tensor) -> Tensor:
        for transform in self._transforms:
            loc = transform(loc)
        return loc

    def _first(self, td):
        head = self.actor.module[-1]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            reference = self.actor(td.clone())
        params = self.actor.get_dist_params(td.clone())
        dist = head.get_dist(params)
        self._transforms = list(getattr(dist, "transforms", []))
        names = {
            (k[-1] if isinstance(k, tuple) else k): v
            for k, v in zip(head.dist_keys, head.in_keys, strict=True)
        }
        self._loc_key, self._action_key = names.get("loc"), head.dist_sample_keys[0]
        self._mode = "actor"
        if not (isinstance(dist, TanhNormal) and not dist.tanh_loc and self._loc_key):
            return reference
        expected = reference.get(self._action_key)
        modes = ["params"]
        net = self.actor.module[0]
        if len(self.actor.module) == 2 and type(net) is TensorDictModule:
            if self._loc_key in net.out_keys:
                self._loc_index = net.out_keys.index(self._loc_key)
                modes.insert(0, "direct")
        for mode in modes:
            try:
                action = self._action(self._loc(td.clone(), mode))
            except Exception:  # noqa: BLE001 - a path that does not apply falls back
                continue
            if action.shape == expected.shape and bool(torch.equal(action, expected)):
                self._mode = mode
                break
        return reference


class AFORTrunk(nn.Module):
    """The AFOR upper level: per-robot encoder, then :class:`AFORMessagePassing`.

    The encoder is a :class:`torchrl.modules.MLP` with ``len(encoder_cells) + 1`` linear layers
    (four by default, as in the paper), each followed by ReLU, the last one included: the paper's
    "four linear layers followed by ReLU activation", and ``W`` after it is linear anyway.

    Positions come either from their own tensor (``forward(observation, position)``) or, with
    ``position_slice``, from features of the observation (``forward(observation)``).

    Args:
        observation_dim: size ``F`` of a robot's observation ``s_i``.
        comm_radius: radius of the communication graph.
        position_slice: where the positions are in the observation; ``None``: passed separately.
        encoder_cells: hidden widths of the encoder.
        latent_dim: size of ``z_i`` and ``h_i``.
        aggregation, normalize_by_degree, message_cells: see :class:`AFORMessagePassing`.
        device: where the parameters live.

    Shapes:
        ``forward(observation [*batch, n, F], position [*batch, n, 2] | None)
        -> h [*batch, n, latent_dim]``.
    """

    def __init__(
        self,
        observation_dim: int,
        *,
        comm_radius: float,
        position_slice: slice | None = None,
        encoder_cells: Sequence[int] = DEFAULT_ENCODER_CELLS,
        latent_dim: int = DEFAULT_LATENT_DIM,
        aggregation: str = "afor",
        normalize_by_degree: bool = False,
        message_cells: int = DEFAULT_MESSAGE_CELLS,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if position_slice is not None:
            selected = range(*position_slice.indices(observation_dim))
            if len(selected) != POSITION_DIM:
                raise ValueError(
                    f"position_slice={position_slice} selects {len(selected)} of the "
                    f"{observation_dim} observation features; positions need {POSITION_DIM}"
                )
        self.position_slice = position_slice
        self.encoder = MLP(
            in_features=observation_dim,
            out_features=latent_dim,
            num_cells=list(encoder_cells),
            activation_class=nn.ReLU,
            activate_last_layer=True,
            device=device,
        )
        self.message_passing = AFORMessagePassing(
            latent_dim,
            comm_radius=comm_radius,
            aggregation=aggregation,
            normalize_by_degree=normalize_by_degree,
            message_cells=message_cells,
            device=device,
        )

    def forward(self, observation: Tensor, position: Tensor | None = None) -> Tensor:
        if self.position_slice is not None:
            position = observation[..., self.position_slice]
        return self.message_passing(self.encoder(observation), position)


class AFORNetwork(nn.Module):
    """A trunk and a head in one module: ``head(trunk(observation, position))``.

    The actor and the critic of :func:`make_afor_actor_critic` with separate trunks are each
    one such module in one :class:`~tensordict.nn.TensorDictModule`: the embedding ``h`` passes
    from trunk to head as a tensor, without the TensorDict writes, reads and key selection of a
    :class:`~tensordict.nn.TensorDictSequential` (7 % of a PPO update on a 400-frame minibatch,
    ``results/train_throughput.md``).

    Args:
        trunk: an :class:`AFORTrunk`.
        head: any module on its output, e.g. the policy head ``φ``.

    Shapes:
        ``forward(observation [*batch, n, F], position [*batch, n, 2] | None) -> head(h)``.
    """

    def __init__(self, trunk: AFORTrunk, head: nn.Module) -> None:
        super().__init__()
        self.trunk = trunk
        self.head = head

    def forward(self, observation: Tensor, position: Tensor | None = None) -> Tensor:
        return self.head(self.trunk(observation, position))

    def _load_from_state_dict(
        self, state_dict: dict[str, Tensor], prefix: str, *args: object, **kwargs: object
    ) -> None:
        # State dicts of afor_trl before AFORNetwork (checkpoints of format 1) hold trunk and
        # head as the two modules of a TensorDictSequential: their keys <prefix>0.module.* and
        # <prefix>1.module.* are this module's <prefix>trunk.* and <prefix>head.*, with the
        # parameters in the same order (an optimiser state still fits). Keys of this layout
        # never start with those prefixes.
        for old, new in (
            (f"{prefix}0.module.", f"{prefix}trunk."),
            (f"{prefix}1.module.", f"{prefix}head."),
        ):
            for key in [key for key in state_dict if key.startswith(old)]:
                state_dict[new + key[len(old) :]] = state_dict.pop(key)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def _sibling(key: NestedKey, name: str) -> NestedKey:
    """The key ``name`` in the same group as ``key``: ``("agents", "obs") -> ("agents", name)``."""
    if isinstance(key, str):
        return name
    return (*key[:-1], name)


def _agent_spec(specs: Composite, key: NestedKey, what: str) -> TensorSpec:
    """The leaf spec at ``key``, shaped ``[..., n_agents, F]``, or a ValueError naming the key."""
    if key not in specs.keys(include_nested=True, leaves_only=True):
        available = sorted(str(k) for k in specs.keys(include_nested=True, leaves_only=True))
        raise ValueError(f"{what} key {key!r} is not in the specs; available: {available}")
    spec = specs[key]
    if len(spec.shape) < 2:
        raise ValueError(
            f"{what} spec {key!r} has shape {tuple(spec.shape)}; expected [..., n_agents, F]"
        )
    return spec


def make_afor_actor_critic(
    env_or_specs: EnvBase | Composite,
    *,
    comm_radius: float,
    observation_key: NestedKey = ("agents", "observation"),
    position_key: NestedKey = ("agents", "position"),
    position_slice: slice | None = None,
    action_key: NestedKey | None = None,
    aggregation: str = "afor",
    normalize_by_degree: bool = False,
    shared_trunk: bool = False,
    encoder_cells: Sequence[int] = DEFAULT_ENCODER_CELLS,
    latent_dim: int = DEFAULT_LATENT_DIM,
    head_cells: int = DEFAULT_HEAD_CELLS,
    message_cells: int = DEFAULT_MESSAGE_CELLS,
    critic_encoder_cells: Sequence[int] | None = None,
    critic_latent_dim: int | None = None,
    critic_head_cells: int | None = None,
    device: torch.device | str | None = None,
) -> tuple[ProbabilisticActor, TensorDictSequential]:
    """Build the AFOR actor and critic for a TorchRL multi-agent env from its specs (the
    module docstring describes both, with separate or shared trunks, and has an example).

    Args:
        env_or_specs: a multi-agent :class:`~torchrl.envs.EnvBase` (its unbatched full
            observation and action specs are used), or an unbatched :class:`Composite` holding
            the observation (and position) and action entries.
        comm_radius: radius of the communication graph, in position units (> 0; ``inf``:
            fully connected).
        observation_key: per-robot observation ``[*batch, n, F]``; its group (the key minus
            its last element) also holds the intermediate and output keys.
        position_key: per-robot positions ``[*batch, n, 2]``; unused when ``position_slice``
            is given.
        position_slice: take the positions from ``observation[..., position_slice]`` instead.
        action_key: the action entry; defaults to ``env.action_key``, or
            ``("agents", "action")`` for a Composite. Its spec must be :class:`Bounded`.
        aggregation, normalize_by_degree, message_cells: see :class:`AFORMessagePassing`.
        shared_trunk: one trunk for actor and critic.
        encoder_cells, latent_dim: see :class:`AFORTrunk`.
        head_cells: hidden width of the policy and value heads.
        critic_encoder_cells, critic_latent_dim, critic_head_cells: the critic's own widths
            (``None``: the actor's; a narrower critic makes updates cheaper). With
            ``shared_trunk=True`` only ``critic_head_cells`` may differ.
        device: where the parameters live; defaults to the env's / specs' device.

    Returns:
        ``(actor, critic)``. The actor writes ``(*group, "loc" | "scale")`` (pre-tanh) and
        ``action_key`` ``[*batch, n, A]``, and its log-probability ``[*batch, n]`` (key in
        ``actor.log_prob_keys``); the critic ``(*group, "state_value")`` ``[*batch, n, 1]``.
        The embedding ``h`` stays inside the modules.

    Raises:
        ValueError: a key missing from the specs, a spec not shaped ``[..., n_agents, F]``,
            team sizes that disagree, positions that are not 2-D, an unbounded action spec, a
            non-positive ``comm_radius`` or width, an unknown ``aggregation``, or critic trunk
            widths with ``shared_trunk=True``.
        TypeError: ``env_or_specs`` is neither an env nor a Composite.
    """
    specs, action_key, device = _specs_of(env_or_specs, action_key, device)
    critic_widths = (critic_encoder_cells, critic_latent_dim, critic_head_cells)
    critic_encoder_cells, critic_latent_dim, critic_head_cells = _critic_widths(
        shared_trunk, (encoder_cells, latent_dim, head_cells), critic_widths
    )
    observation_dim, action_spec, trunk_in_keys = _trunk_inputs(
        specs, observation_key, position_key, position_slice, action_key
    )

    def make_trunk(encoder_cells: Sequence[int], latent_dim: int) -> AFORTrunk:
        return AFORTrunk(
            observation_dim,
            comm_radius=comm_radius,
            position_slice=position_slice,
            encoder_cells=encoder_cells,
            latent_dim=latent_dim,
            aggregation=aggregation,
            normalize_by_degree=normalize_by_degree,
            message_cells=message_cells,
            device=device,
        )

    # Built in this order (actor trunk, critic trunk, policy head, value head) whatever
    # shared_trunk is: the order fixes which random draws initialise each, so that a seed
    # gives the initial parameters the shipped policies were trained from.
    actor_trunk = make_trunk(encoder_cells, latent_dim)
    critic_trunk = (
        actor_trunk if shared_trunk else make_trunk(critic_encoder_cells, critic_latent_dim)
    )
    policy_head = _policy_head(latent_dim, head_cells, action_spec.shape[-1], device)
    value_head = _head_mlp(critic_latent_dim, critic_head_cells, 1, device)

    networks = _shared_trunk_networks if shared_trunk else _separate_networks
    policy, critic = networks(
        (actor_trunk, policy_head), (critic_trunk, value_head), trunk_in_keys, observation_key
    )
    return _probabilistic_actor(policy, observation_key, action_key, action_spec, device), critic


def _specs_of(
    env_or_specs: EnvBase | Composite,
    action_key: NestedKey | None,
    device: torch.device | str | None,
) -> tuple[Composite, NestedKey, torch.device | str | None]:
    """The unbatched specs of an env or a Composite, with the action key and device that
    ``None`` stands for."""
    if isinstance(env_or_specs, EnvBase):
        specs = env_or_specs.full_observation_spec_unbatched.clone()
        specs.update(env_or_specs.full_action_spec_unbatched)
        action_key = env_or_specs.action_key if action_key is None else action_key
        device = env_or_specs.device if device is None else device
    elif isinstance(env_or_specs, Composite):
        specs = env_or_specs
        action_key = ("agents", "action") if action_key is None else action_key
        device = specs.device if device is None else device
    else:
        raise TypeError(
            f"env_or_specs must be an EnvBase or a Composite, got {type(env_or_specs).__name__}"
        )
    return specs, action_key, device


def _critic_widths(
    shared_trunk: bool,
    actor: tuple[Sequence[int], int, int],
    critic: tuple[Sequence[int] | None, int | None, int | None],
) -> tuple[Sequence[int], int, int]:
    """The critic's ``(encoder_cells, latent_dim, head_cells)``, each ``None`` the actor's
    (``actor``: the same three), once every width of both is checked."""
    encoder_cells, latent_dim, head_cells = actor
    critic_encoder_cells, critic_latent_dim, critic_head_cells = critic
    if shared_trunk and (critic_encoder_cells is not None or critic_latent_dim is not None):
        raise ValueError(
            "shared_trunk=True: actor and critic have one trunk, so critic_encoder_cells and "
            "critic_latent_dim must be None (only critic_head_cells may differ)"
        )
    critic_encoder_cells = encoder_cells if critic_encoder_cells is None else critic_encoder_cells
    critic_latent_dim = latent_dim if critic_latent_dim is None else critic_latent_dim
    critic_head_cells = head_cells if critic_head_cells is None else critic_head_cells
    widths = {
        "encoder_cells": encoder_cells,
        "critic_encoder_cells": critic_encoder_cells,
        "latent_dim": [latent_dim],
        "critic_latent_dim": [critic_latent_dim],
        "head_cells": [head_cells],
        "critic_head_cells": [critic_head_cells],
    }
    for name, cells in widths.items():
        if not len(cells) or min(cells) < 1:
            raise ValueError(f"{name} must be positive widths, got {cells}")
    return critic_encoder_cells, critic_latent_dim, critic_head_cells


def _trunk_inputs(
    specs: Composite,
    observation_key: NestedKey,
    position_key: NestedKey,
    position_slice: slice | None,
    action_key: NestedKey,
) -> tuple[int, Bounded, list[NestedKey]]:
    """``(observation_dim, action_spec, trunk_in_keys)``, once the observation, action (and
    position) specs are checked: per robot, of one team size, the action bounded."""
    observation_spec = _agent_spec(specs, observation_key, "observation")
    n_agents, observation_dim = observation_spec.shape[-2:]
    action_spec = _agent_spec(specs, action_key, "action")
    if not isinstance(action_spec, Bounded):
        raise ValueError(
            f"action spec {action_key!r} is {type(action_spec).__name__}; TanhNormal needs a "
            "Bounded spec"
        )
    entries = {"action": (action_key, action_spec)}
    trunk_in_keys = [observation_key]
    if position_slice is None:
        position_spec = _agent_spec(specs, position_key, "position")
        if position_spec.shape[-1] != POSITION_DIM:
            raise ValueError(
                f"position spec {position_key!r} has {position_spec.shape[-1]} features per "
                f"robot; expected {POSITION_DIM}"
            )
        entries["position"] = (position_key, position_spec)
        trunk_in_keys.append(position_key)
    for what, (key, spec) in entries.items():
        if spec.shape[-2] != n_agents:
            raise ValueError(
                f"{what} spec {key!r} is for {spec.shape[-2]} agents, observation "
                f"{observation_key!r} for {n_agents}"
            )
    return observation_dim, action_spec, trunk_in_keys


def _head_mlp(
    in_features: int, cells: int, out_features: int, device: torch.device | str | None
) -> MLP:
    """Two linear layers with a ReLU between them: the policy head ``φ`` and the value head."""
    return MLP(
        in_features=in_features,
        out_features=out_features,
        depth=1,
        num_cells=cells,
        activation_class=nn.ReLU,
        device=device,
    )


def _policy_head(
    latent_dim: int, cells: int, action_dim: int, device: torch.device | str | None
) -> nn.Sequential:
    """``φ``: ``h [*batch, n, latent_dim] -> (loc, scale)``, each ``[*batch, n, action_dim]``
    (the scale made positive by :class:`~tensordict.nn.NormalParamExtractor`)."""
    return nn.Sequential(
        _head_mlp(latent_dim, cells, 2 * action_dim, device), NormalParamExtractor()
    )


def _shared_trunk_networks(
    actor: tuple[AFORTrunk, nn.Module],
    critic: tuple[AFORTrunk, nn.Module],
    trunk_in_keys: list[NestedKey],
    observation_key: NestedKey,
) -> tuple[TensorDictSequential, TensorDictSequential]:
    """``(policy, critic)`` of their ``(trunk, head)``, the actor's trunk in both: a module of
    its own in each sequence, which writes the embedding ``(*group, "embedding")`` for the
    heads (:func:`single_pass_loss_networks` keeps it there)."""
    (trunk, policy_head), (_, value_head) = actor, critic
    embedding_key = _sibling(observation_key, "embedding")
    loc_key, scale_key = _sibling(observation_key, "loc"), _sibling(observation_key, "scale")
    value_key = _sibling(observation_key, "state_value")
    trunk_module = TensorDictModule(trunk, in_keys=trunk_in_keys, out_keys=[embedding_key])
    # The embedding stays out of the outputs: a rollout would otherwise store latent_dim
    # floats per robot and step.
    policy = TensorDictSequential(
        trunk_module,
        TensorDictModule(policy_head, in_keys=[embedding_key], out_keys=[loc_key, scale_key]),
        selected_out_keys=[loc_key, scale_key],
    )
    critic = TensorDictSequential(
        trunk_module,
        ValueOperator(value_head, in_keys=[embedding_key], out_keys=[value_key]),
        selected_out_keys=[value_key],
    )
    return policy, critic


def _separate_networks(
    actor: tuple[AFORTrunk, nn.Module],
    critic: tuple[AFORTrunk, nn.Module],
    trunk_in_keys: list[NestedKey],
    observation_key: NestedKey,
) -> tuple[TensorDictModule, ValueOperator]:
    """``(policy, critic)``, each one :class:`AFORNetwork` of its ``(trunk, head)``."""
    loc_key, scale_key = _sibling(observation_key, "loc"), _sibling(observation_key, "scale")
    policy = TensorDictModule(
        AFORNetwork(*actor), in_keys=trunk_in_keys, out_keys=[loc_key, scale_key]
    )
    value_key = _sibling(observation_key, "state_value")
    return policy, ValueOperator(AFORNetwork(*critic), in_keys=trunk_in_keys, out_keys=[value_key])


def _probabilistic_actor(
    policy: TensorDictModule,
    observation_key: NestedKey,
    action_key: NestedKey,
    action_spec: Bounded,
    device: torch.device | str | None,
) -> ProbabilisticActor:
    """The actor: ``policy``'s loc and scale, then a :class:`~torchrl.modules.TanhNormal` in
    the bounds of ``action_spec``, writing the action and its log-probability."""
    loc_key, scale_key = _sibling(observation_key, "loc"), _sibling(observation_key, "scale")
    return ProbabilisticActor(
        module=policy,
        in_keys=[loc_key, scale_key],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={
            "low": action_spec.space.low.to(device),
            "high": action_spec.space.high.to(device),
        },
        return_log_prob=True,
    )


def shared_trunk_of(actor: nn.Module, critic: nn.Module) -> TensorDictModule | None:
    """The trunk that ``actor`` and ``critic`` hold once, when they are a
    :func:`make_afor_actor_critic` pair with ``shared_trunk=True``; ``None`` for any other
    pair of networks."""
    try:
        trunk = actor.module[0][0]  # ProbabilisticActor → TensorDictSequential(trunk, head)
    except (AttributeError, IndexError, TypeError):
        return None
    shared = isinstance(critic, TensorDictSequential) and critic[0] is trunk
    return trunk if shared else None


def single_pass_loss_networks(
    actor: ProbabilisticActor, critic: TensorDictSequential
) -> tuple[ProbabilisticActor, TensorDictModule]:
    """The networks to give :class:`~torchrl.objectives.ClipPPOLoss` so that a shared trunk
    runs once per minibatch instead of twice (TorchRL's "single call to the common module"
    pattern of the ``PPOLoss`` docs).

    Returns ``(loss_actor, value_head)``: ``loss_actor`` is ``actor`` with the embedding
    ``(*group, "embedding")`` kept in its output, ``value_head`` the critic's head, which reads
    that embedding. Inside ``ClipPPOLoss.forward`` the actor runs first (the policy ratio), then
    the critic on the same TensorDict, so the value loss reads the embedding just computed, with
    its graph: the value loss trains the trunk through the same single pass, and the losses and
    gradients are those of ``ClipPPOLoss(actor, critic)`` (tested).

    Both networks are made of the modules of ``actor`` and ``critic``: no parameter is copied.
    The value head alone cannot estimate advantages on rollouts that hold no embedding, so
    compute them with the full ``critic`` before the loss, e.g.
    ``GAE(gamma=..., lmbda=..., value_network=critic)``, as :func:`afor_trl.ppo.add_advantages`
    does; ``ClipPPOLoss.forward`` then finds the advantages and does not run its own estimator.

    Args:
        actor, critic: the pair of :func:`make_afor_actor_critic` with ``shared_trunk=True``.

    Raises:
        ValueError: ``actor`` and ``critic`` do not hold the same trunk module.
    """
    trunk = shared_trunk_of(actor, critic)
    if trunk is None:
        raise ValueError(
            "actor and critic do not share their trunk: build them with "
            "make_afor_actor_critic(..., shared_trunk=True)"
        )
    distribution = actor.module[-1]
    loss_actor = ProbabilisticActor(
        module=TensorDictSequential(*actor.module[0]),  # the trunk, then the policy head
        in_keys=distribution.in_keys,
        out_keys=distribution.out_keys[:1],
        spec=actor.spec[distribution.out_keys[0]],
        distribution_class=distribution.distribution_class,
        distribution_kwargs=distribution.distribution_kwargs,
        return_log_prob=distribution.return_log_prob,
    )
    return loss_actor, critic[1]

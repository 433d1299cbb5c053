"""One round of message passing over the radius graph of the robot positions: the AFOR upper
level's aggregation (paper eq. 1, docs/definitions.md §5) and DGNN's.

Every tensor is shaped ``[*batch, n, F]`` (``n`` robots); the layer is vmap-safe and exports to
``torch.export`` and ONNX (no in-place writes, no data-dependent Python branches). Nothing
depends on the team size.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torchrl.modules import MLP

__all__ = ["AGGREGATIONS", "AFORMessagePassing", "radius_graph"]

AGGREGATIONS = ("afor", "afor_split", "afor_mean", "dgnn")
"""``"afor"``: the paper's eq. (1) as written, ``W z_i + Σ_j W (z_j − z_i)``;
``"afor_split"``: separate self and neighbour weights, ``W_s z_i + W_n Σ_j (z_j − z_i)``;
``"afor_mean"``: the same with the mean over neighbours, ``W_s z_i + W_n mean_j (z_j − z_i)``
(a robot's own weight no longer depends on its degree, nor the scale on the team size);
``"dgnn"``: ``W z_i + Σ_j MLP(z_j − z_i)`` (Blumenkamp et al., ICRA 2022)."""
SPLIT_AGGREGATIONS = ("afor_split", "afor_mean")

# The paper gives no layer widths (they are in its unpublished supplement).
DEFAULT_MESSAGE_CELLS = 128


def _check_comm_radius(comm_radius: float) -> float:
    comm_radius = float(comm_radius)
    # `not >` also refuses NaN.
    if not comm_radius > 0:
        raise ValueError(f"comm_radius must be > 0 (inf: fully connected), got {comm_radius}")
    return comm_radius


def radius_graph(positions: Tensor, comm_radius: float) -> Tensor:
    """Dense adjacency of the radius graph, without self-loops.

    Args:
        positions: ``[*batch, n, d]`` robot positions.
        comm_radius: communication radius; ``float("inf")`` connects every pair.

    Returns:
        ``[*batch, n, n]`` bool, ``adjacency[..., i, j]`` is ``True`` iff
        ``‖p_i − p_j‖ ≤ comm_radius`` and ``j ≠ i``.
    """
    comm_radius = _check_comm_radius(comm_radius)
    # Squared distances, per coordinate on [*batch, n, n] (no [*batch, n, n, 2] of offsets to
    # reduce over its last dim: half the time), and no sqrt, whose gradient is NaN at 0.
    squared = 0
    for coordinate in positions.unbind(-1):
        offsets = coordinate.unsqueeze(-2) - coordinate.unsqueeze(-1)
        squared = offsets * offsets + squared
    within = squared <= comm_radius**2
    n = positions.shape[-2]
    not_self = ~torch.eye(n, dtype=torch.bool, device=positions.device)
    return within & not_self


def _with_diagonal(matrix: Tensor, diagonal: Tensor) -> Tensor:
    """``matrix`` ``[..., n, n]`` with its diagonal replaced by ``diagonal`` ``[..., n]``,
    without in-place writes (``torch.export`` and the ONNX exporter need functional graphs)."""
    n = matrix.shape[-1]
    eye = torch.eye(n, dtype=torch.bool, device=matrix.device)
    return torch.where(eye, diagonal.unsqueeze(-1), matrix)


class AFORMessagePassing(nn.Module):
    """One round of message passing over the radius graph of the robot positions.

    ``aggregation="afor"`` (paper eq. 1)::

        h_i = W z_i + Σ_{j∈N(i)} W (z_j − z_i) = W ((I + A − diag(deg)) z)_i

    computed with one product by that ``[n, n]`` matrix (``A`` the adjacency), without an
    ``[n, n, F]`` tensor of differences. ``aggregation="dgnn"`` (Blumenkamp et al. 2022)::

        h_i = W z_i + Σ_{j∈N(i)} MLP(z_j − z_i)

    which needs the ``[*batch, n, n, hidden]`` pairwise hidden layer, masked by ``A``. ``W`` is a
    bias-free linear map (the paper's "learnable weight matrix"); the message MLP has two linear
    layers with a ReLU between them.

    Read literally, eq. (1) is ``W ((1 − deg_i) z_i + Σ_j z_j)``: a robot's own state weighs
    ``1 − deg_i`` (0 with one neighbour, −3 in a connected five, −7 in a connected nine, and
    it changes as the radius graph does). ``aggregation="afor_split"`` gives self and
    neighbour terms weights of their own, ``h_i = W_s z_i + W_n Σ_j (z_j − z_i)``, and
    ``"afor_mean"`` averages the neighbour term, ``h_i = W_s z_i + W_n mean_j (z_j − z_i)``,
    whose scale is the same for any team size (``docs/design_notes.md`` gives how they compared).

    With ``normalize_by_degree=True`` the neighbour sum is divided by ``max(deg_i, 1)``, so the
    scale of ``h_i`` does not grow with the number of neighbours. The default (``False``) is the
    paper's plain sum.

    Args:
        in_features: size ``F`` of ``z_i``.
        out_features: size of ``h_i``; defaults to ``in_features``.
        comm_radius: radius of the graph, in position units; ``float("inf")`` connects all.
        aggregation: one of :data:`AGGREGATIONS`.
        normalize_by_degree: average instead of sum over neighbours.
        message_cells: hidden width of the DGNN message MLP (unused by ``"afor"``).
        device: where the parameters live.

    Shapes:
        ``forward(z [*batch, n, F], positions [*batch, n, d]) -> h [*batch, n, out_features]``.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int | None = None,
        *,
        comm_radius: float,
        aggregation: str = "afor",
        normalize_by_degree: bool = False,
        message_cells: int = DEFAULT_MESSAGE_CELLS,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if aggregation not in AGGREGATIONS:
            raise ValueError(f"aggregation must be one of {AGGREGATIONS}, got {aggregation!r}")
        out_features = in_features if out_features is None else out_features
        self.comm_radius = _check_comm_radius(comm_radius)
        self.aggregation = aggregation
        self.normalize_by_degree = normalize_by_degree
        # The split forms apply [W_s W_n] to [z_i, m_i] (m_i the neighbour term): one product.
        split = aggregation in SPLIT_AGGREGATIONS
        self.weight = nn.Linear(
            2 * in_features if split else in_features, out_features, bias=False, device=device
        )
        self.message = (
            MLP(
                in_features=in_features,
                out_features=out_features,
                depth=1,
                num_cells=message_cells,
                activation_class=nn.ReLU,
                device=device,
            )
            if aggregation == "dgnn"
            else None
        )

    def forward(self, z: Tensor, positions: Tensor) -> Tensor:
        adjacency = radius_graph(positions, self.comm_radius).to(z.dtype)
        degree = adjacency.sum(-1, keepdim=True)
        if self.aggregation in SPLIT_AGGREGATIONS:
            # m_i = s_i Σ_j A_ij (z_j − z_i) = (N z)_i, N = s (A − diag(deg)), s = 1 for the sum
            # and 1 / max(deg, 1) for the mean (an isolated robot's m_i is 0).
            mixing = adjacency
            diagonal = degree.squeeze(-1)
            if self.aggregation == "afor_mean" or self.normalize_by_degree:
                scale = degree.clamp_min(1.0)
                mixing, diagonal = adjacency / scale, diagonal / scale.squeeze(-1)
            # Functional (no in-place copy), so that torch.export and ONNX take it.
            mixing = _with_diagonal(mixing, -diagonal)
            return self.weight(torch.cat([z, mixing @ z], dim=-1))
        if self.message is None:
            # z_i + s_i Σ_j A_ij (z_j − z_i) = (M z)_i with M = I + s (A − diag(deg)), s the
            # degree normalisation (1 for the plain sum): one [n, n] × [n, F] product, where the
            # term-by-term form makes four [n, F]-sized passes forward and more backward.
            # M's diagonal is 1 − s_i deg_i, its other entries s_i A_ij.
            mixing, diagonal = adjacency, degree.squeeze(-1)
            if self.normalize_by_degree:
                # Dividing by max(deg, 1) leaves isolated robots (deg = 0) at h_i = W z_i.
                scale = degree.clamp_min(1.0)
                mixing, diagonal = adjacency / scale, diagonal / scale.squeeze(-1)
            # Functional (no in-place copy), so that torch.export and ONNX take it.
            mixing = _with_diagonal(mixing, 1.0 - diagonal)
            return self.weight(mixing @ z)
        return self.aggregate(z, z, adjacency)  # DGNN (its factorised message MLP)

    def aggregate(self, z: Tensor, received: Tensor, adjacency: Tensor) -> Tensor:
        """``h_i`` from robot ``i``'s own ``z_i`` and the embeddings it *received*:
        ``received[..., j, :]`` is what robot ``j`` sent (possibly some steps ago) and
        ``adjacency[..., i, j]`` whether ``i`` got it. ``aggregate(z, z, radius_graph(p, R))``
        equals ``forward(z, p)``; decentralised execution (:mod:`afor_trl.decentralised`)
        passes delayed embeddings and a graph with dropped messages. Shapes: ``z`` and
        ``received`` ``[*batch, n, F]``, ``adjacency`` ``[*batch, n, n]``."""
        adjacency = adjacency.to(z.dtype)
        degree = adjacency.sum(-1, keepdim=True)
        if self.message is not None:
            # DGNN: Σ_j A_ij MLP(z'_j − z_i) with MLP = L2 ∘ ReLU ∘ L1. L1 is affine, so its
            # pairwise input is W1 z'_j − W1 z_i + b1 (one product per robot, not per pair), and
            # L2 is affine, so it moves out of the sum: W2 Σ_j A_ij ReLU(·) + deg_i b2. Only the
            # ReLU and the masked sum see the [..., n, n, hidden] pairs (1.83× faster,
            # benchmarks/message_passing.py).
            first, second = self.message[0], self.message[-1]
            u_self = nn.functional.linear(z, first.weight)
            u_sent = u_self if received is z else nn.functional.linear(received, first.weight)
            hidden = (u_sent.unsqueeze(-3) - u_self.unsqueeze(-2) + first.bias).relu()
            pooled = (adjacency.unsqueeze(-2) @ hidden).squeeze(-2)
            messages = nn.functional.linear(pooled, second.weight) + degree * second.bias
            if self.normalize_by_degree:
                messages = messages / degree.clamp_min(1.0)
            return self.weight(z) + messages
        # Σ_j A_ij (z'_j − z_i) = (A z')_i − deg_i z_i, scaled by 1 / max(deg, 1) for the mean.
        neighbours = adjacency @ received - degree * z
        if self.aggregation == "afor_mean" or self.normalize_by_degree:
            neighbours = neighbours / degree.clamp_min(1.0)
        if self.aggregation in SPLIT_AGGREGATIONS:
            return self.weight(torch.cat([z, neighbours], dim=-1))
        return self.weight(z + neighbours)

    def extra_repr(self) -> str:
        return (
            f"comm_radius={self.comm_radius}, aggregation={self.aggregation!r}, "
            f"normalize_by_degree={self.normalize_by_degree}"
        )

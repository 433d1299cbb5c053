"""Wall segments laid out for the simulator's hot path: nearest-wall distances and ray casts.

:class:`WallTable` holds each sub-env's wall segments (:attr:`envs.corridor.Corridor.walls`) in
the simulator's internal layout (:mod:`envs.batched`) and answers, for robots at ``[2, n, B]``,
the distance and vector to the nearest wall point, the vector to every segment, and the range
along evenly spaced rays. :func:`envs.corridor.segment_distance` is the plain batch-first form
of the same distance.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from envs.batched import dot

__all__ = ["WallTable"]

# Slack of :meth:`WallTable.near` over float rounding in the distances it reuses (m, plus a
# millionth of the coordinates' magnitude): a segment a little beyond the reach may be kept,
# none within it is left out.
_NEAR_SLACK = 1e-3
# A robot farther than this (m) from where the last distances were taken has its sub-env's
# distances taken afresh by :meth:`WallTable.near` (a reset or a teleport).
_NEAR_FRESH = 0.25
# The largest float32: a ray's range on a miss before the cap (WallTable.ray_ranges).
_LARGE = float(torch.finfo(torch.float32).max)
# The most (ray, segment, point) terms WallTable.ray_ranges casts at once (a chunk of sub-envs):
# 2^20, about 4 MB per buffer. On a 2-core AMD EPYC VM, 2^19 to 2^21 were within noise of each
# other, and all sub-envs at once (9.2M terms at 4,096 sub-envs of 5 robots, 56 segments) took
# 2.5 times as long.
_RAY_CHUNK = 1 << 20


class WallTable:
    """Wall segments laid out for the hot path (docs/definitions.md §1 distances, exactly).

    Per sub-env, each segment ``a + t·e`` (``t`` in [0, 1]) is stored as ``[S, 1, B]`` tables,
    sub-envs innermost, so that the distance from ``[2, n, B]`` points to every segment is a
    dozen contiguous elementwise passes over reused ``[S, n, B]`` buffers. The nearest segment
    is found with a single integer ``amin``: the squared distance's bit pattern (order
    preserving for floats >= 0) with its lowest bits replaced by the segment index; the vector
    to the nearest point is then gathered for that segment and the distance is its norm.

    With ``ray_dirs`` ``[R, 2]`` it also casts those rays from the points
    (:meth:`ray_ranges`), on ``[R, S, n, B]`` buffers, the terms that depend on the walls and
    rays alone kept from one :meth:`update` to the next.

    :meth:`near` answers which segments lie within a given reach of each point, from the
    squared distances the last :meth:`distance` call left in its buffers (the simulator's
    dynamics take them every step, at the proposed positions): the braking layer
    (:mod:`envs.braking`) then checks each robot against those segments only.
    """

    def __init__(
        self,
        walls: Tensor,
        n: int,
        ray_dirs: Tensor | None = None,
        key_bits: Tensor | None = None,
    ) -> None:
        B, S = walls.shape[:2]
        dev = walls.device
        self._ray_dirs = ray_dirs
        if ray_dirs is not None:
            R = ray_dirs.shape[0]
            self._ux, self._uy = ray_dirs.t()[:, :, None, None, None]  # [R, 1, 1, 1] each
            self._safe = torch.empty(R, S, 1, B, device=dev)  # cross(u, e), kept off 0
            self._parallel = torch.empty(R, S, 1, B, dtype=torch.bool, device=dev)
            self._miss = torch.empty(R, S, 1, B, device=dev)  # L where parallel, else −L
        self._ray_buffers: tuple[Tensor, Tensor] | None = None  # made by the first ray cast
        self._bits = max(1, (S - 1).bit_length())
        # Each sub-env's key width: its own segment count's (key_bits), which a concatenation
        # of sims with fewer segments keeps, its extra segments padding far outside the world.
        own = torch.full((B,), self._bits, dtype=torch.long, device=dev)
        self._env_bits = own if key_bits is None else key_bits.to(dev, torch.long).clone()
        if self._env_bits.shape != (B,) or bool(
            ((self._env_bits < 1) | (self._env_bits > self._bits)).any()
        ):
            raise ValueError(
                f"key_bits must be [{B}] integers in [1, {self._bits}] (the table's {S} "
                f"segments), got {tuple(self._env_bits.shape)}"
            )
        self._uniform = bool((self._env_bits == self._bits).all())
        if not self._uniform:
            low = (1 << self._env_bits) - 1  # [B]
            self._key_low = low.to(torch.int32)[None, :]  # [1, B]
            self._key_high = (~low).to(torch.int32)[None, None, :]  # [1, 1, B]
            self._near_scale = 1 + torch.pow(2.0, self._env_bits - 20).float()  # [B]
        # a (x, y), e (x, y), then ex/|e|^2, ey/|e|^2, -(a.e)/|e|^2: one table, so that the
        # terms of any (segment, sub-env) pairs are gathered in one index_select (params).
        self._params = torch.empty(7, S, 1, B, device=dev)
        self._a, self._e, self._proj = self._params.split([2, 2, 3])
        self._index = torch.arange(S, dtype=torch.int32, device=dev)[:, None, None]
        self._t = torch.empty(S, n, B, device=dev)
        self._d = torch.empty(2, S, n, B, device=dev)  # point -> nearest point of each segment
        self._key = self._t.view(torch.int32)
        # What near() reuses: the points of the last distance() call, and the sub-envs whose
        # walls changed since (their buffered distances are to the old walls).
        self._near_points: Tensor | None = None
        self._pairs: tuple | None = None  # near_pairs' tables, for one [S, n, B] shape
        self._near_stale = torch.ones(B, dtype=torch.bool, device=dev)
        self.update(torch.arange(B, device=dev), walls)

    def update(self, idx: Tensor, walls: Tensor) -> None:
        """Replaces the walls of sub-envs ``idx`` with ``walls`` ``[len(idx), S, 2, 2]``."""
        a = walls[:, :, 0].permute(2, 1, 0).unsqueeze(2)  # [2, S, 1, m]
        e = (walls[:, :, 1] - walls[:, :, 0]).permute(2, 1, 0).unsqueeze(2)
        inv = 1.0 / (e[0] * e[0] + e[1] * e[1]).clamp_min(1e-12)
        self._a[..., idx] = a
        self._e[..., idx] = e
        self._proj[..., idx] = torch.stack(
            [e[0] * inv, e[1] * inv, -(a[0] * e[0] + a[1] * e[1]) * inv]
        )
        self._near_stale[idx] = True
        # Python-level views, made once: the hot path then issues no indexing calls.
        self._ax, self._ay = self._a.unbind(0)
        self._ex, self._ey = self._e.unbind(0)
        self._fx, self._fy, self._c = self._proj.unbind(0)
        self._dx, self._dy = self._d.unbind(0)
        if self._ray_dirs is not None:
            ex, ey = self._ex[..., idx], self._ey[..., idx]  # [S, 1, m]
            denom = self._ux * ey - self._uy * ex  # [R, S, 1, m]
            parallel = denom.abs() <= 1e-9
            self._safe[..., idx] = torch.where(parallel, torch.full_like(denom, 1e-9), denom)
            self._parallel[..., idx] = parallel
            self._miss[..., idx] = torch.where(parallel, _LARGE, -_LARGE)

    def ray_ranges(self, p: Tensor, ray_range: float) -> Tensor:
        """``[R, n, B]`` distance from points ``p`` ``[2, n, B]`` to the nearest wall along each
        ray, capped at ``ray_range``: the ray ``p + t·u`` meets segment ``a + s·e`` where
        ``t = cross(a − p, e) / cross(u, e)`` and ``s = cross(a − p, u) / cross(u, e)``, a hit
        when ``t ≥ 0`` and ``0 ≤ s ≤ 1`` (parallel ones never hit).

        The hit test is float arithmetic, not boolean masks (which cost several times as much
        per element on a CPU): ``m = max(−s, s − 1, −t)`` is positive exactly where the ray
        misses, so ``max(t, sign(m)·L)`` (``L`` the largest float) is ``t`` on a hit and ``L``
        on a miss; a parallel segment's table entry ``L`` (else ``−L``) lifts it likewise; the
        nearest is the minimum, capped at ``ray_range``. The sub-envs go in chunks of at most
        :data:`_RAY_CHUNK` (ray, segment, point) terms, so that the buffers stay in cache.
        The same bits as the masks of :meth:`ray_ranges_masked` (``tests/test_geometry.py``);
        about half its time on random corridors at 600 to 4,096 sub-envs of 5 robots."""
        if self._ray_dirs is None:
            raise ValueError("this WallTable casts no rays: build it with ray_dirs")
        R, S, _, B = self._safe.shape
        n = p.shape[1]
        chunk = min(B, max(1, _RAY_CHUNK // (R * S * n)))
        if self._ray_buffers is None or self._ray_buffers[0].shape != (4, S, n, chunk):
            self._ray_buffers = (
                torch.empty(4, S, n, chunk, device=p.device),  # a − p (x, y), cross, tmp
                torch.empty(3, R, S, n, chunk, device=p.device),  # t, s, tmp
            )
        pairs, casts = self._ray_buffers
        out = p.new_empty(R, n, B)
        for b0 in range(0, B, chunk):
            m = min(chunk, B - b0)
            sub = slice(b0, b0 + m)
            rel_x, rel_y, num, num_tmp = pairs[..., :m]
            t, s, tmp = casts[..., :m]
            torch.sub(self._ax[..., sub], p[0, :, sub], out=rel_x)
            torch.sub(self._ay[..., sub], p[1, :, sub], out=rel_y)
            torch.mul(rel_x, self._ey[..., sub], out=num)
            torch.mul(rel_y, self._ex[..., sub], out=num_tmp)
            safe = self._safe[..., sub]
            torch.div(num.sub_(num_tmp), safe, out=t)
            torch.mul(rel_x, self._uy, out=s)
            torch.mul(rel_y, self._ux, out=tmp)
            s.sub_(tmp).div_(safe)
            torch.sub(s, 1.0, out=tmp)
            torch.maximum(tmp, s.neg_(), out=tmp)
            torch.maximum(tmp, torch.neg(t, out=s), out=s)  # m: > 0 exactly on a miss
            torch.maximum(t, s.sign_().mul_(_LARGE), out=t)
            torch.maximum(t, self._miss[..., sub], out=t)
            out[..., sub] = t.amin(dim=1)
        return out.clamp_(max=ray_range)

    def ray_ranges_masked(self, p: Tensor, ray_range: float) -> Tensor:
        """:meth:`ray_ranges` with boolean masks, over all sub-envs at once: the definition,
        each miss and each parallel segment filled with ``ray_range`` before the minimum."""
        if self._ray_dirs is None:
            raise ValueError("this WallTable casts no rays: build it with ray_dirs")
        rel_x, rel_y = self._ax - p[0], self._ay - p[1]
        t = (rel_x * self._ey).sub_(rel_y * self._ex).div(self._safe)
        s = (rel_x * self._uy).sub_(rel_y * self._ux).div_(self._safe)
        hit = t.ge(0.0).logical_and_(s.ge(0.0)).logical_and_(s.le(1.0))
        t.masked_fill_(hit.logical_not_(), ray_range).masked_fill_(self._parallel, ray_range)
        return t.amin(dim=1).clamp_(max=ray_range)

    def vectors(self, p: Tensor) -> Tensor:
        """``[2, S, n, B]`` vector from points ``p`` ``[2, n, B]`` to the nearest point of
        each segment (fresh tensors, the buffers of :meth:`distance` untouched)."""
        return torch.stack(self.vectors_to(self._params, *p.unbind(0)))

    @property
    def key_bits(self) -> Tensor:
        """``[B]`` the low bits of each sub-env's nearest-segment key that hold a segment's
        index: ``(S − 1).bit_length()`` (at least 1) of its own segment count ``S``, which
        decides how exact ties between segments break. A table of more segments keeps a
        sub-env's own width (``key_bits`` of the constructor) where its extra segments lie far
        outside the world, so that sims of different segment counts concatenate to the bit."""
        return self._env_bits

    @property
    def num_segments(self) -> int:
        """``S``, the wall segments of each sub-env."""
        return self._params.shape[1]

    @property
    def params(self) -> Tensor:
        """``[7, S·B]`` each segment's terms (``a_x, a_y, e_x, e_y``, then the projection's
        ``e_x/|e|², e_y/|e|², −(a·e)/|e|²``), column ``s·B + b`` for segment ``s`` of sub-env
        ``b`` (a view: do not write)."""
        return self._params.view(7, -1)

    @staticmethod
    def vectors_to(
        params: Tensor | Sequence[Tensor], px: Tensor, py: Tensor
    ) -> tuple[Tensor, Tensor]:
        """``(x, y)`` of the vector from points ``(px, py)`` to the nearest point of the
        segments whose seven terms are ``params`` (``[7, ...]`` or seven tensors: columns of
        :attr:`params`, in any layout that broadcasts against the points): :meth:`vectors`'
        arithmetic op for op, so that a segment and a point give the same bits either way."""
        ax, ay, ex, ey, fx, fy, c = params
        t = torch.addcmul(c, fx, px).addcmul_(fy, py).clamp_(0.0, 1.0)
        return torch.addcmul(ax - px, t, ex), torch.addcmul(ay - py, t, ey)

    def near(self, p: Tensor, reach: Tensor) -> Tensor:
        """``[S, n, B]`` bool: which segments may lie within ``reach`` ``[n, B]`` (m) of the
        points ``p`` ``[2, n, B]``. Every segment within reach is marked; a few a little beyond
        it may be (a superset, by :data:`_NEAR_SLACK`).

        The squared distances come from the last :meth:`distance` call, taken at points up to
        a step's move away: a point ``m`` from where its distances were taken is within
        ``reach`` of a segment only if that segment was within ``reach + m`` of it then. Sub-envs
        whose walls changed since, or whose robots moved farther than :data:`_NEAR_FRESH`, are
        measured afresh."""
        slack = _NEAR_SLACK + 1e-6 * float(p.abs().amax())
        if self._near_points is None or self._near_points.shape != p.shape:
            return self._near_fresh(p, reach, slack)
        shift = p - self._near_points
        moved2 = dot(shift, shift)  # [n, B]
        fresh = self._near_stale | moved2.amax(dim=0).gt(_NEAR_FRESH**2)
        bound = moved2.sqrt_().add_(reach).add_(slack)
        # The buffered keys are d² with their lowest `bits` bits replaced: 2^(bits − 23) apart.
        scale = 1 + 2.0 ** (self._bits - 20) if self._uniform else self._near_scale
        near = self._t < bound.mul_(bound).mul_(scale)
        envs = fresh.nonzero().squeeze(1)
        if envs.numel():
            sub = self._near_fresh(
                p.index_select(2, envs), reach.index_select(1, envs), slack, envs
            )
            near.index_copy_(2, envs, sub)
        return near

    def near_pairs(self, p: Tensor, reach: Tensor) -> tuple[Tensor, Tensor]:
        """The (segment, robot) pairs of :meth:`near` as a list, by segment, then robot:
        ``(robot, column)``, robot ``i·B + b`` of the points ``[2, n, B]`` flattened and column
        ``s·B + b`` of :attr:`params`."""
        near = self.near(p, reach)
        pair = near.view(-1).nonzero().squeeze(1)
        if self._pairs is None or self._pairs[0] != near.shape:
            s, i, b = torch.meshgrid(
                *(torch.arange(k, device=near.device) for k in near.shape), indexing="ij"
            )
            B = near.shape[2]
            self._pairs = (near.shape, (i * B + b).flatten(), (s * B + b).flatten())
        return self._pairs[1].index_select(0, pair), self._pairs[2].index_select(0, pair)

    def _near_fresh(
        self, p: Tensor, reach: Tensor, slack: float, envs: Tensor | None = None
    ) -> Tensor:
        """:meth:`near` from distances taken now, for sub-envs ``envs`` (all when None)."""
        params = self._params if envs is None else self._params.index_select(3, envs)
        wx, wy = self.vectors_to(params, p[0], p[1])  # [S, n, m]
        bound = (reach + slack) ** 2 * (1 + 1e-4)
        return (wx * wx).add_(wy * wy).lt(bound)

    def distance(self, p: Tensor) -> tuple[Tensor, Tensor]:
        """Nearest-wall distance ``[n, B]`` and vector to the nearest wall point ``[2, n, B]``
        for points ``p`` ``[2, n, B]``."""
        px, py = p.unbind(0)
        t, dx, dy = self._t, self._dx, self._dy
        torch.addcmul(self._c, self._fx, px, out=t).addcmul_(self._fy, py).clamp_(0.0, 1.0)
        torch.sub(self._ax, px, out=dx).addcmul_(t, self._ex)
        torch.sub(self._ay, py, out=dy).addcmul_(t, self._ey)
        torch.mul(dx, dx, out=t).addcmul_(dy, dy)
        if self._uniform:
            low = (1 << self._bits) - 1
            key = self._key.bitwise_and_(~low).bitwise_or_(self._index)
            k = key.amin(dim=0).bitwise_and_(low).long()
        else:  # each sub-env's own key width
            key = self._key.bitwise_and_(self._key_high).bitwise_or_(self._index)
            k = key.amin(dim=0).bitwise_and_(self._key_low).long()
        vec = self._d.gather(1, k.expand(2, 1, *k.shape)).squeeze(1)
        # For near(): the keys (d² with their lowest bits replaced, as floats) and the points.
        if self._near_points is None or self._near_points.shape != p.shape:
            self._near_points = p.clone()
        else:
            self._near_points.copy_(p)
        self._near_stale.zero_()
        return dot(vec, vec).sqrt_(), vec

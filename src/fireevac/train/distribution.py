"""The policy's action distribution as plain tensor functions: TorchRL's ``TanhNormal``, made lean.

The actor's TorchRL form (``ActorCritic.actor``: ``NormalParamExtractor`` then
``TanhNormal(tanh_loc=True, upscale=loc_bound, low, high)``) stays available
(``ClipPPOLoss`` reads it).  Building that distribution object costs more than
the network itself for a 256-frame sub-batch, so collection, deployment
(``TrainedTeam``) and the PPO update (:mod:`fireevac.train.loss`) compute the
same numbers here, from the actor head's output; ``tests/test_ppo_loss.py`` checks
that they equal TorchRL's to 1e-5 (log-probabilities, the entropy estimate,
the loss and its gradients).

The distribution (TorchRL 0.15's definitions, followed exactly):

- head output ``[..., 2D]`` split into ``raw_loc`` and ``raw_scale``;
- ``scale = max(softplus(raw_scale + softplus^-1(1 - 0.01)) + 0.01, scale_min)``
  (``biased_softplus_1.0``), then ``min(scale, scale_max)`` where a cap is set
  (``ModelConfig.scale_max``, beyond TorchRL: the noise anneal);
- ``loc = upscale * tanh(raw_loc / upscale) + (high - low) / 2 + low``, added in
  TorchRL's order (so the deterministic action is TorchRL's to the last bit):
  TorchRL shifts the pre-tanh location by the middle of the bounds (so for
  ``r`` in [0, 6] the untrained policy's r is near 6, see docs/training.md);
- ``u ~ Normal(loc, scale)``, ``action = mid + half * tanh(u)`` with
  ``half = (high - low) / 2`` and tanh clamped to +-(1 - 1e-6);
- ``log p(action) = sum_d [log N(u; loc, scale) - log(1 - tanh(u)^2) - log half]``,
  ``u = atanh(clamp((action - mid) / half))``.

The entropy has no closed form; as in ``ClipPPOLoss`` it is estimated by
``-log p`` of one reparameterised draw scored at its exact pre-image.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


def angle_dims(low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Which action numbers are angles (bounds -pi..pi, whose ends are the same heading), as booleans."""
    return torch.isclose(low, torch.tensor(-math.pi)) & torch.isclose(high, torch.tensor(math.pi))


def angle_difference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a - b`` for angles: the difference wrapped to [-pi, pi)."""
    return torch.remainder(a - b + math.pi, 2 * math.pi) - math.pi


_TANH_LIM = 1.0 - torch.finfo(torch.float32).resolution
_SCALE_FLOOR = 0.01
_SCALE_BIAS = math.log(math.expm1(1.0 - _SCALE_FLOOR))  # softplus^-1(bias - min_val) of biased_softplus_1.0


class SquashedNormal:
    """The bounded action distribution of ``ActorCritic`` (see the module docstring)."""

    def __init__(
        self,
        low: torch.Tensor,
        high: torch.Tensor,
        upscale: float,
        scale_min: float,
        scale_max: float | None = None,
        hint_eps: float = 1e-3,
        pinned: torch.Tensor | None = None,
    ):
        self.mid = (high + low) / 2
        self.half = (high - low) / 2
        self.low = low
        self.log_half = self.half.log()
        self.upscale = float(upscale)
        self.scale_min = float(scale_min)
        self.scale_max = None if scale_max is None else float(scale_max)
        self.hint_eps = float(hint_eps)
        # the action numbers held at the proposal (ModelConfig.pinned_actions) and 1 / 0 weights of the others
        self.pinned = None if pinned is None or not bool(pinned.any()) else pinned.to(torch.bool)
        self.free = None if self.pinned is None else (~self.pinned).to(low.dtype)

    def params(self, head_out: torch.Tensor, hint: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loc, scale)`` of the pre-tanh Normal from the actor head's output.  With ``hint`` (a proposed
        joint action in physical units, ``ModelConfig.scripted_hint``) the location is a residual over it:
        ``origin(hint) + upscale * tanh(raw_loc / upscale)``, the residual zero in the pinned numbers."""
        raw_loc, raw_scale = head_out.chunk(2, -1)
        scale = (F.softplus(raw_scale + _SCALE_BIAS) + _SCALE_FLOOR).clamp_min(self.scale_min)
        if self.scale_max is not None:
            scale = scale.clamp_max(self.scale_max)
        if hint is not None:
            residual = (raw_loc / self.upscale).tanh() * self.upscale
            if self.free is not None:
                residual = residual * self.free
            return self.origin(hint.reshape(raw_loc.shape)) + residual, scale
        loc = (raw_loc / self.upscale).tanh() * self.upscale + self.half + self.low
        return loc, scale

    def rescale(self, action: torch.Tensor) -> torch.Tensor:
        """Actions in physical units rescaled to [-1, 1] by the bounds (as the network reads them)."""
        return ((action - self.mid) / self.half).clamp(-1.0, 1.0)

    def origin(self, hint: torch.Tensor) -> torch.Tensor:
        """The pre-image of a proposed action (physical units): ``atanh`` of it rescaled to [-1, 1] and
        clamped to [-1 + hint_eps, 1 - hint_eps] (a bound has no finite pre-image)."""
        lim = 1.0 - self.hint_eps
        return self.rescale(hint).clamp(-lim, lim).atanh()

    def _score(self, u: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """``log p`` of the action whose pre-image is ``u`` (summed over the action numbers that are not
        pinned)."""
        normal = -((u - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
        ladj = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u)) + self.log_half
        return self._sum(normal - ladj)

    def _sum(self, terms: torch.Tensor) -> torch.Tensor:
        """``terms`` summed over the action numbers that are not pinned."""
        return (terms if self.free is None else terms * self.free).sum(-1)

    def log_prob(self, action: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """``log p(action)`` of actions in physical units (the stored, sampled ones)."""
        y = ((action - self.mid) / self.half).clamp(-_TANH_LIM, _TANH_LIM)
        return self._score(y.atanh(), loc, scale)

    def squash(self, u: torch.Tensor) -> torch.Tensor:
        """The action of the pre-image ``u``."""
        return self.mid + self.half * u.tanh().clamp(-_TANH_LIM, _TANH_LIM)

    def sample(
        self,
        loc: torch.Tensor,
        scale: torch.Tensor,
        generator: torch.Generator | None = None,
        hint: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A draw (no gradient) and its log-probability, scored at its exact pre-image; the pinned numbers
        are the proposal ``hint`` (physical units) itself, and score nothing."""
        u = torch.normal(loc, scale, generator=generator)
        action = self.squash(u)
        if self.pinned is not None:
            if hint is None:
                raise ValueError("pinned action numbers are the scripted proposal's, and no proposal was given")
            action = torch.where(self.pinned, hint.reshape(action.shape), action)
        return action, self._score(u, loc, scale)

    def deterministic(self, loc: torch.Tensor, hint: torch.Tensor | None = None) -> torch.Tensor:
        """The deterministic action: the squashed location.  With ``hint`` (the residual policy's proposal,
        physical units) it is the proposal moved by what the residual moves the squashed location,
        ``hint + squash(loc) - squash(origin(hint))``, within the bounds: the squashed location to within
        ``hint_eps`` of the range (the clamp before the atanh), and a zero residual gives the proposal to
        the last bit (the rounding of ``tanh(atanh(.))`` would otherwise move a rescuer by a millionth of a
        cell, which a field-of-view edge can turn into another observation)."""
        if hint is None:
            return self.squash(loc)
        hint = hint.reshape(loc.shape)
        return torch.minimum(torch.maximum(hint + (self.squash(loc) - self.squash(self.origin(hint))), self.low),
                             self.mid + self.half)  # fmt: skip

    def normal_entropy(self, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """The entropy of the pre-tanh Normal (summed over the action numbers): ``log scale + log sqrt(2 pi
        e)`` per number, the same wherever the location is (``TrainConfig.entropy_estimate`` "normal")."""
        return self._sum(scale.log() + _LOG_SQRT_2PI + 0.5).expand(loc.shape[:-1])

    def entropy(self, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """One-draw estimate ``-log p(a)``, ``a`` reparameterised (``ClipPPOLoss``'s estimate of a
        distribution without an analytic entropy; the same random numbers in the same order)."""
        eps = torch.empty((1, *loc.shape), dtype=loc.dtype).normal_()
        u = loc + eps * scale
        return -self._score(u, loc, scale).mean(0)

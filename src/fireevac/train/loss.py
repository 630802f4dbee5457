"""PPO's clipped loss on plain tensors: TorchRL's ``ClipPPOLoss``, term for term, without TensorDicts.

``ClipPPOLoss`` builds a TensorDict and a ``TanhNormal`` object for every
sub-batch; for this small network that costs about as much as the network's
own forward pass.  :func:`ppo_loss` computes the same terms from one trunk
pass (``ActorCritic.evaluate``) and :class:`fireevac.train.distribution.SquashedNormal`:

- advantages standardised over the sub-batch (``normalize_advantage``;
  unbiased std, floored at 1e-6);
- ``loss_objective = -mean(min(w A, clip(w, 1 - eps, 1 + eps) A))``,
  ``w = exp(log p - log p_old)``;
- ``loss_entropy = -entropy_coef * mean(H)``, ``H`` the one-draw estimate (with ``entropy_estimate``
  "normal", the pre-tanh Normal's entropy, which does not depend on the location);
- ``loss_critic = critic_coef * mean(distance(target, V))`` (smooth-L1, L2 or L1);
- with the scripted hint, ``residual``: the mean over steps of the squared distance (summed over the action
  numbers) of the pre-tanh locations from the proposal's pre-images, and with ``residual_coef`` the
  penalty ``loss_residual = residual_coef * residual``.

``tests/test_ppo_loss.py`` checks every loss and every parameter gradient
against ``ClipPPOLoss`` on a fixed batch (to 1e-5).  The logged statistics
(``entropy``, ``kl_approx`` (TorchRL's), ``kl`` (the k3 estimator, never
negative: what ``target_kl`` reads), ``clip_fraction``, ``explained_variance``, and
``action_scale``, the mean pre-tanh scale per action number) are computed over
the whole sub-batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from fireevac.train.model import CRITIC_STATE, HINT, ActorCritic

SUB_BATCH_KEYS = (
    "vector", "grid", "is_init", "h0", "c0", "prev_action", "action", "log_prob", "advantage", "value_target",
)  # fmt: skip
"""What a sub-batch holds: ``[N, T, ...]`` tensors, but the states ``h0, c0 [N, layers, hidden]`` before
each row's first step; with the observation memory also ``mem_vector``, ``mem_grid``; with the scripted hint
``scripted_hint`` (the stored proposal, re-read, never recomputed); with the privileged critic
``critic_state``."""


@dataclass(frozen=True)
class LossSettings:
    """The coefficients of :func:`ppo_loss` (``TrainConfig``'s, see :meth:`from_config`)."""

    clip_epsilon: float = 0.2
    entropy_coef: float = 0.005
    critic_coef: float = 0.5
    loss_critic_type: str = "smooth_l1"
    normalize_advantage: bool = True
    entropy_estimate: str = "sample"
    residual_coef: float = 0.0

    @classmethod
    def from_config(cls, cfg) -> LossSettings:
        """The loss settings of a ``TrainConfig``."""
        return cls(cfg.clip_epsilon, cfg.entropy_coef, cfg.critic_coef, cfg.loss_critic_type, cfg.normalize_advantage,
                   cfg.entropy_estimate, cfg.residual_coef)  # fmt: skip


def memory_of(b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The observation memory's features ``(mem_vector, mem_grid)`` of a batch or sub-batch (None when it
    holds none, as once the batch holds the encoder's inputs, ``ActorCritic.prepare_inputs``; ``mem_grid`` is None
    once the grid is the CNN input, ``GridVectorEncoder.cnn_input``)."""
    return (b["mem_vector"], b.get("mem_grid")) if "mem_vector" in b else None


def distance(target: torch.Tensor, value: torch.Tensor, kind: str) -> torch.Tensor:
    """Element-wise critic loss (TorchRL's ``distance_loss``)."""
    if kind == "smooth_l1":
        return F.smooth_l1_loss(target, value, reduction="none")
    if kind == "l2":
        return F.mse_loss(target, value, reduction="none")
    if kind == "l1":
        return F.l1_loss(target, value, reduction="none")
    raise ValueError(f"unknown critic loss {kind!r}")


def ppo_loss(model: ActorCritic, sub: dict[str, torch.Tensor], s: LossSettings) -> dict[str, torch.Tensor]:
    """The losses (``loss_objective``, ``loss_entropy``, ``loss_critic``; differentiable) and the detached
    statistics of one sub-batch (see :data:`SUB_BATCH_KEYS`)."""
    adv = sub["advantage"]
    if s.normalize_advantage and adv.numel() > 1:
        adv = (adv - adv.mean()) / adv.std().clamp_min(torch.finfo(torch.float32).resolution)
    loc, scale, value = model.evaluate(
        sub["vector"], sub["grid"], sub["is_init"], sub["h0"], sub["c0"], sub.get("prev_action"),
        memory=memory_of(sub), hint=sub.get(HINT), critic_state=sub.get(CRITIC_STATE),
    )  # fmt: skip
    log_prob = model.dist.log_prob(sub["action"], loc, scale)
    log_weight = (log_prob - sub["log_prob"]).unsqueeze(-1)
    gain1 = log_weight.exp() * adv
    clipped = log_weight.clamp(math.log1p(-s.clip_epsilon), math.log1p(s.clip_epsilon))
    gain2 = clipped.exp() * adv
    out = {"loss_objective": -torch.minimum(gain1, gain2).mean()}
    estimate = model.dist.entropy if s.entropy_estimate == "sample" else model.dist.normal_entropy
    if s.entropy_coef > 0:
        entropy = estimate(loc, scale)
        out["loss_entropy"] = (-s.entropy_coef * entropy).mean()
    else:
        with torch.no_grad():
            entropy = estimate(loc, scale)
    hint = sub.get(HINT)
    if hint is not None:  # the residual policy: how far its locations are from the proposal's pre-images
        residual = (loc - model.dist.origin(hint.reshape(loc.shape))).square().sum(-1).mean()
        if s.residual_coef > 0:
            out["loss_residual"] = s.residual_coef * residual
        out["residual"] = residual.detach()
    target = sub["value_target"]
    out["loss_critic"] = (s.critic_coef * distance(target, value, s.loss_critic_type)).mean()
    with torch.no_grad():
        out["entropy"] = entropy.mean()
        out["action_scale"] = scale.reshape(-1, scale.shape[-1]).mean(0)
        out["kl_approx"] = (-log_weight).mean()
        out["kl"] = (log_weight.exp() - 1 - log_weight).mean()  # never negative (Schulman's k3 estimator)
        out["clip_fraction"] = (clipped != log_weight).float().mean()
        out["explained_variance"] = 1.0 - (target - value).var(correction=0) / (
            target.var(correction=0) + torch.finfo(target.dtype).eps
        )
    return out

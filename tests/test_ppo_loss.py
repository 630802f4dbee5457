"""The hand-written PPO loss and action distribution equal TorchRL's."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from fireevac.core.sim import Sim
from fireevac.train.loss import LossSettings, memory_of, ppo_loss
from fireevac.train.memory import MEMORY_CHANNELS
from fireevac.train.model import OBS_GRID, OBS_VECTOR, PREV_ACTION, STATE_C, STATE_H, ActorCritic, ModelConfig

N, T = 6, 8


@pytest.fixture(scope="module")
def sim() -> Sim:
    return Sim(1)


def _model(sim: Sim, seed: int = 0, cfg: ModelConfig | None = None) -> ActorCritic:
    torch.manual_seed(seed)
    m = ActorCritic(sim.layout, (sim.H, sim.W), cfg)
    with torch.no_grad():  # away from the initialisation, so every head and gate matters
        for p in m.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return m


def _batch(sim: Sim, model: ActorCritic, seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    low, high = torch.as_tensor(sim.action_low), torch.as_tensor(sim.action_high)
    L, H = model.trunk.core.num_layers, model.trunk.core.hidden_size
    vector = torch.rand(N, T, sim.vector_size, generator=g)
    grid = (torch.rand(N, T, sim.grid_channels, sim.H, sim.W, generator=g) < 0.3).to(torch.uint8)
    is_init = torch.rand(N, T, generator=g) < 0.2
    h0, c0 = torch.randn(N, L, H, generator=g), torch.randn(N, L, H, generator=g)
    prev = low + (high - low) * torch.rand(N, T, low.numel(), generator=g)
    with torch.no_grad():
        loc, scale, _ = model.evaluate(vector, grid, is_init, h0, c0, prev)
        u = loc + scale * torch.randn(loc.shape, generator=g)
        action = model.dist.squash(u)
        log_prob = model.dist.log_prob(action, loc, scale) + 0.3 * torch.randn(N, T, generator=g)
    return {
        "vector": vector, "grid": grid, "is_init": is_init, "h0": h0, "c0": c0, "prev_action": prev,
        "action": action, "log_prob": log_prob,
        "advantage": torch.randn(N, T, 1, generator=g), "value_target": 2 * torch.randn(N, T, 1, generator=g),
    }  # fmt: skip


def _as_tensordict(b: dict[str, torch.Tensor]) -> TensorDict:
    return TensorDict(
        {
            OBS_VECTOR: b["vector"], OBS_GRID: b["grid"], "is_init": b["is_init"].unsqueeze(-1),
            STATE_H: b["h0"].unsqueeze(1).expand(N, T, *b["h0"].shape[1:]),
            STATE_C: b["c0"].unsqueeze(1).expand(N, T, *b["c0"].shape[1:]),
            PREV_ACTION: b["prev_action"], "action": b["action"], "action_log_prob": b["log_prob"],
            "advantage": b["advantage"], "value_target": b["value_target"],
        },
        batch_size=[N, T],
    )  # fmt: skip


def _grads(model: ActorCritic, loss: torch.Tensor) -> dict[str, torch.Tensor]:
    model.zero_grad(set_to_none=True)
    loss.backward()
    return {k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("critic", ["smooth_l1", "l2"])
def test_hand_written_loss_equals_clip_ppo_loss(sim, critic):
    model = _model(sim)
    b = _batch(sim, model)
    s = LossSettings(clip_epsilon=0.2, entropy_coef=0.05, critic_coef=0.5, loss_critic_type=critic)
    ref_loss = ClipPPOLoss(
        model.actor, model.critic, clip_epsilon=0.2, entropy_bonus=True, entropy_coeff=0.05, critic_coeff=0.5,
        loss_critic_type=critic, normalize_advantage=True, functional=False,
    )  # fmt: skip
    torch.manual_seed(7)
    ref = ref_loss(_as_tensordict(b))
    ref_total = ref["loss_objective"] + ref["loss_entropy"] + ref["loss_critic"]
    ref_grads = _grads(model, ref_total)
    torch.manual_seed(7)
    mine = ppo_loss(model, b, s)
    total = mine["loss_objective"] + mine["loss_entropy"] + mine["loss_critic"]
    grads = _grads(model, total)
    for k in ("loss_objective", "loss_entropy", "loss_critic"):
        assert torch.allclose(mine[k], ref[k], rtol=1e-5, atol=1e-5), (k, float(mine[k]), float(ref[k]))
    assert float(ref["clip_fraction"]) > 0  # the clipping is exercised
    assert set(grads) == set(ref_grads) and len(grads) > 10
    for k, g in grads.items():
        assert torch.allclose(g, ref_grads[k], rtol=1e-4, atol=1e-5), (k, float((g - ref_grads[k]).abs().max()))
    # the test has teeth: another entropy draw or an unnormalised advantage changes the numbers
    torch.manual_seed(8)
    assert not torch.allclose(ppo_loss(model, b, s)["loss_entropy"], ref["loss_entropy"], atol=1e-5)
    raw = ppo_loss(model, b, LossSettings(0.2, 0.05, 0.5, critic, normalize_advantage=False))
    assert not torch.allclose(raw["loss_objective"], ref["loss_objective"], atol=1e-5)


def _memory_batch(sim, cfg: ModelConfig) -> tuple[ActorCritic, dict[str, torch.Tensor], LossSettings]:
    """A network of ``cfg``, a batch for it (with random memory features where it reads them) and loss settings."""
    model = _model(sim, seed=5, cfg=cfg)
    b = _batch(sim, _model(sim, seed=5), seed=6)
    if cfg.memory:
        g = torch.Generator().manual_seed(9)
        b["mem_vector"] = torch.rand(N, T, model.trunk.encoder.memory_vector, generator=g)
        b["mem_grid"] = torch.rand(N, T, MEMORY_CHANNELS, sim.H, sim.W, generator=g)
    return model, b, LossSettings(entropy_coef=0.05)


def _losses_and_grads(model: ActorCritic, b: dict[str, torch.Tensor], s: LossSettings):
    """``ppo_loss`` of ``b`` (with the same entropy draw every time) and the gradients of the total loss."""
    torch.manual_seed(7)
    out = ppo_loss(model, b, s)
    return out, _grads(model, out["loss_objective"] + out["loss_entropy"] + out["loss_critic"])


@pytest.mark.parametrize("cfg", [ModelConfig(), ModelConfig(terrain_channels=True), ModelConfig(memory=True)])
def test_update_on_the_cnn_input_equals_the_raw_grid(sim, cfg):
    """The PPO update converts a batch's grids once (``GridVectorEncoder.cnn_input``): the same losses and
    gradients, to the bit, as from the raw uint8 grids (and the memory's grid channels)."""
    model, b, s = _memory_batch(sim, cfg)
    raw, raw_grads = _losses_and_grads(model, b, s)
    prepared = dict(b, grid=model.trunk.encoder.cnn_input(b["grid"], b.get("mem_grid")))
    prepared.pop("mem_grid", None)
    assert prepared["grid"].dtype == torch.float32
    assert prepared["grid"].shape[2] == sim.grid_channels - (0 if cfg.terrain_channels else 4) + 2 * cfg.memory
    mine, grads = _losses_and_grads(model, prepared, s)
    for k in ("loss_objective", "loss_entropy", "loss_critic"):
        assert torch.equal(mine[k], raw[k]), k
    assert set(grads) == set(raw_grads)
    assert all(torch.equal(grads[k], raw_grads[k]) for k in grads)
    if cfg.memory:  # the memory's grid channels are read: other numbers there change the loss
        other = dict(b, mem_grid=b["mem_grid"].flip(-1))
        torch.manual_seed(7)
        assert not torch.equal(ppo_loss(model, other, s)["loss_critic"], raw["loss_critic"])


@pytest.mark.parametrize(
    "cfg", [ModelConfig(), ModelConfig(relative_features=False, previous_action=False), ModelConfig(memory=True)]
)
def test_update_on_the_prepared_inputs_equals_the_raw_batch(sim, cfg):
    """The PPO update builds the encoder's inputs once per batch (``ActorCritic.prepare_inputs``: the CNN
    input and the vector MLP's input, with the relative features, the previous action and the memory's
    vector): the same losses and gradients as from the raw batch (to float rounding: the features are
    computed over the whole batch instead of per sub-batch)."""
    model, b, s = _memory_batch(sim, cfg)
    raw, raw_grads = _losses_and_grads(model, b, s)
    prepared = model.prepare_inputs(b)
    assert not {"prev_action", "mem_vector", "mem_grid"} & set(prepared)
    assert prepared["vector"].shape == (N, T, model.trunk.encoder.vector_in)
    mine, grads = _losses_and_grads(model, prepared, s)
    for k in ("loss_objective", "loss_entropy", "loss_critic"):
        torch.testing.assert_close(mine[k], raw[k], rtol=1e-6, atol=1e-6, msg=k)
    assert set(grads) == set(raw_grads)
    for k in grads:
        torch.testing.assert_close(grads[k], raw_grads[k], rtol=1e-5, atol=1e-6)
    with torch.no_grad():
        v_raw = model.evaluate(b["vector"], b["grid"], b["is_init"], b["h0"], b["c0"], b["prev_action"],
                               value_only=True, memory=memory_of(b))[2]  # fmt: skip
        v_mine = model.evaluate(prepared["vector"], prepared["grid"], b["is_init"], b["h0"], b["c0"], None,
                                value_only=True)[2]  # fmt: skip
    torch.testing.assert_close(v_mine, v_raw, rtol=1e-6, atol=1e-6)
    # the previous action (and the memory's vector) are in the prepared vector: other ones change the loss
    other = dict(b, prev_action=b["prev_action"].flip(0))
    if cfg.memory:
        other["mem_vector"] = b["mem_vector"].flip(0)
    torch.manual_seed(7)
    changed = ppo_loss(model, model.prepare_inputs(other), s)["loss_critic"]
    assert (cfg.previous_action or cfg.memory) != bool(torch.equal(changed, raw["loss_critic"]))


def test_lean_log_prob_and_step_equal_torchrl_actor(sim):
    model = _model(sim, seed=3)
    b = _batch(sim, model, seed=4)
    td = _as_tensordict(b)
    with torch.no_grad():
        ref = model.actor.get_dist(td).log_prob(b["action"])
        loc, scale, _ = model.evaluate(b["vector"], b["grid"], b["is_init"], b["h0"], b["c0"], b["prev_action"])
        mine = model.dist.log_prob(b["action"], loc, scale)
    assert torch.allclose(mine, ref, atol=1e-5)
    # one collection step: the same state update and value as the TensorDict modules, and the deterministic
    # action TrainedTeam takes
    step = TensorDict(
        {k: v[:, 0] for k, v in td.items(include_nested=True, leaves_only=True)}, batch_size=[N]
    )  # fmt: skip
    from tensordict.nn import InteractionType, set_interaction_type

    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        model.actor(step)
        model.critic(step)
        a, lp, v, h1, c1 = model.act(
            b["vector"][:, 0], b["grid"][:, 0], b["is_init"][:, 0], b["h0"], b["c0"], b["prev_action"][:, 0],
            deterministic=True,
        )  # fmt: skip
    assert torch.allclose(h1, step["next", STATE_H], atol=1e-6) and torch.allclose(c1, step["next", STATE_C], atol=1e-6)
    assert torch.allclose(v, step["state_value"], atol=1e-6)
    assert torch.allclose(a, step["action"], atol=1e-5)
    assert torch.allclose(lp, model.actor.get_dist(step).log_prob(a), atol=1e-4)


def test_init_scale_sets_the_untrained_policys_scale(sim):
    from fireevac.train.model import ModelConfig

    for init in (1.0, 0.3):
        torch.manual_seed(0)
        m = ActorCritic(sim.layout, (sim.H, sim.W), ModelConfig(init_scale=init))  # fmt: skip
        embed = torch.randn(50, m.trunk.embed_size)
        with torch.no_grad():
            _, scale = m.dist.params(m.actor_head(embed))
        assert abs(float(scale.mean()) - init) < 0.02 * init + 0.01


def test_rescuer_motion_counts_moves_inside_episodes(sim):
    from fireevac.train.diagnostics import rescuer_motion

    layout = sim.layout.obs
    T = 5
    v = torch.zeros(1, T, sim.vector_size)
    row = layout.rescuer_index(0, "row")
    # rescuer 0 moves on the transitions 0->1 and 1->2; 2->3 starts a new episode (not counted); then it stays
    v[0, :, row] = torch.tensor([0.0, 1.0, 2.0, 5.0, 5.0]) / (sim.H - 1)
    is_init = torch.tensor([[True, False, False, True, False]])
    moved = rescuer_motion(v, is_init, layout, (sim.H, sim.W))
    assert moved.shape == (layout.n_rescuers,)
    assert torch.allclose(moved, torch.tensor([2 / 3, 0.0]))


def test_first_steps_reports_what_the_team_does():
    from fireevac.train.diagnostics import first_steps

    rows = first_steps("scripted", episodes=4, steps=3)
    assert [r["step"] for r in rows] == [1, 2, 3]
    assert rows[0]["moved_llr"] == 1.0 and rows[0]["running"] == 1.0  # the scripted LLR sets off at once
    assert all(0 <= r["evacuee_seen"] <= 1 and r["llr_distance"] > 0 for r in rows)


def test_scale_cap_is_the_same_in_both_forms_of_the_distribution(sim):
    """The noise anneal's cap (ModelConfig.scale_max) bounds the scale of the lean path and of the TorchRL
    actor alike, so collection, the update and TrainedTeam agree; None lifts it."""
    model = _model(sim, seed=5, cfg=ModelConfig(init_scale=0.8))
    b = _batch(sim, model, seed=6)
    td = _as_tensordict(b)
    with torch.no_grad():
        _, free, _ = model.evaluate(b["vector"], b["grid"], b["is_init"], b["h0"], b["c0"], b["prev_action"])
        cap = 0.5 * float(free.median())
        model.set_scale_max(cap)
        loc, scale, _ = model.evaluate(b["vector"], b["grid"], b["is_init"], b["h0"], b["c0"], b["prev_action"])
        assert torch.equal(scale, free.clamp_max(cap)) and bool((free > cap).any())
        ref = model.actor.get_dist(td).log_prob(b["action"])
        assert torch.allclose(model.dist.log_prob(b["action"], loc, scale), ref, atol=1e-5)
        model.actor(td)
        assert float(td["scale"].max()) <= cap and model.cfg.scale_max == cap
        model.set_scale_max(None)
        _, again, _ = model.evaluate(b["vector"], b["grid"], b["is_init"], b["h0"], b["c0"], b["prev_action"])
    assert torch.equal(again, free)
    with pytest.raises(ValueError, match="scale_max"):
        model.set_scale_max(0.0)


def test_the_normal_entropy_rewards_the_scale_alone_where_the_sampled_one_pulls_to_the_middle(sim):
    """The one-draw estimate of the squashed entropy moves a location toward the middle of its bounds
    (its tanh Jacobian); the pre-tanh Normal's entropy leaves the location alone (``entropy_estimate``)."""
    dist = _model(sim).dist
    D = int(dist.mid.numel())
    loc = torch.full((4096, D), 1.5, requires_grad=True)  # every number toward its upper bound
    scale = torch.full((4096, D), 0.3, requires_grad=True)
    torch.manual_seed(0)
    dist.entropy(loc, scale).mean().backward()
    assert (loc.grad < 0).all()  # more entropy: toward the middle
    loc.grad = scale.grad = None
    dist.normal_entropy(loc, scale).mean().backward()
    assert loc.grad is None or torch.count_nonzero(loc.grad) == 0
    torch.testing.assert_close(scale.grad, torch.full_like(scale, 1 / (0.3 * 4096)))


def test_the_loss_rewards_the_chosen_entropy(sim):
    model = _model(sim)
    b = _batch(sim, model)
    sample = ppo_loss(model, b, LossSettings())
    normal = ppo_loss(model, b, LossSettings(entropy_estimate="normal"))
    assert torch.equal(sample["loss_objective"], normal["loss_objective"])
    with torch.no_grad():
        loc, scale, _ = model.evaluate(b["vector"], b["grid"], b["is_init"], b["h0"], b["c0"], b["prev_action"])
    torch.testing.assert_close(normal["loss_entropy"], -0.005 * model.dist.normal_entropy(loc, scale).mean())
    assert not torch.allclose(sample["loss_entropy"], normal["loss_entropy"])


def test_an_unknown_entropy_estimate_is_refused_by_name():
    from fireevac.settings import ConfigError
    from fireevac.train.config import TrainConfig

    assert LossSettings.from_config(TrainConfig().with_overrides(["entropy_estimate=normal"])).entropy_estimate == (
        "normal"
    )
    with pytest.raises(ConfigError, match="entropy_estimate must be one of sample, normal"):
        TrainConfig().with_overrides(["entropy_estimate=gaussian"])

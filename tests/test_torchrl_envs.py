"""The public TorchRL environments: ``fireevac.TorchEnv`` (the team's joint action) and
``fireevac.TorchMultiAgentEnv`` (one group per rescuer kind), with TorchRL's own tools."""

from __future__ import annotations

import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")
torchrl = pytest.importorskip("torchrl")

from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import fireevac  # noqa: E402
from fireevac.config import SimConfig  # noqa: E402


def test_import_fireevac_does_not_import_torch() -> None:
    code = "import sys, fireevac; fireevac.VectorEnv; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_torch_env_takes_keyword_settings_over_a_config() -> None:
    env = fireevac.TorchEnv(num_envs=3, llr__speed=3, max_steps=40, seed=0)
    assert env.batch_size == torch.Size([3])
    assert env.sim.config.llr.speed == 3 and env.sim.config.max_steps == 40
    over = fireevac.TorchEnv(2, config=SimConfig.from_kwargs(max_steps=30), fire__p_fire=0.5)
    assert over.sim.config.max_steps == 30 and over.sim.config.fire.p_fire == 0.5
    check_env_specs(env)
    with pytest.raises(TypeError, match="unknown configuration key 'llr.sped'"):
        fireevac.TorchEnv(2, llr__sped=3)


def test_gymnasium_made_env_runs_under_torchrl_gym_env() -> None:
    """TorchRL's ``GymEnv`` passes ``frameskip=`` and retries without it on ``TypeError``."""
    from torchrl.envs import GymEnv

    env = GymEnv(fireevac.envs.GYM_ID, max_steps=20)
    check_env_specs(env)
    rollout = env.rollout(25, break_when_any_done=False)
    assert rollout.batch_size == torch.Size([25])


@pytest.mark.parametrize("team", [("hlr", "llr"), ("hlr", "llr", "llr")], ids=["default", "two-llr"])
def test_multi_agent_env_has_one_group_per_kind_and_passes_check_env_specs(team: tuple[str, ...]) -> None:
    B = 3
    env = fireevac.TorchMultiAgentEnv(B, rescuers=team, max_steps=15, seed=1)
    n = {k: team.count(k) for k in ("hlr", "llr")}
    assert env.group_map == {k: [f"{k}_{i}" for i in range(n[k])] for k in ("hlr", "llr")}
    check_env_specs(env)
    td = env.rollout(40, break_when_any_done=False)  # several ends and partial resets
    V = env.sim.vector_size
    for g, width in (("hlr", 2), ("llr", 3)):
        assert td[g, "observation", "vector"].shape == (B, 40, n[g], V)
        assert td[g, "action"].shape == (B, 40, n[g], width)
        assert td["next", g, "reward"].shape == (B, 40, n[g], 1)
        assert td["next", g, "done"].shape == (B, 40, n[g], 1)
        # the team reward and end, the same for every agent
        assert torch.equal(td["next", g, "reward"], td["next", "hlr", "reward"][..., :1, :].expand(-1, -1, n[g], 1))
        assert torch.equal(td["next", g, "done"].any(-2), td["next", "done"])
    assert td["next", "done"].any()


def test_multi_agent_env_feeds_multi_agent_mlp_and_clip_ppo_loss() -> None:
    from tensordict.nn import NormalParamExtractor
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    torch.manual_seed(0)
    env = fireevac.TorchMultiAgentEnv(4, max_steps=10, seed=2)
    V = env.sim.vector_size
    group = "llr"
    n, width = len(env.group_map[group]), env.full_action_spec[group, "action"].shape[-1]
    policy_net = torch.nn.Sequential(
        MultiAgentMLP(V, 2 * width, n, centralized=False, share_params=True, depth=1, num_cells=16),
        NormalParamExtractor(),
    )
    module = TensorDictModule(
        policy_net, in_keys=[(group, "observation", "vector")], out_keys=[(group, "loc"), (group, "scale")]
    )
    spec = env.full_action_spec[group, "action"]
    actor = ProbabilisticActor(
        module,
        spec=spec,
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[(group, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low[0], "high": spec.space.high[0]},  # one env's bounds [n, a]
        return_log_prob=True,
        log_prob_key=(group, "sample_log_prob"),
    )
    critic = TensorDictModule(
        MultiAgentMLP(V, 1, n, centralized=True, share_params=True, depth=1, num_cells=16),
        in_keys=[(group, "observation", "vector")],
        out_keys=[(group, "state_value")],
    )

    def act(td):  # the other group acts at random
        td = actor(td)
        td.set(("hlr", "action"), env.full_action_spec["hlr", "action"].rand())
        return td

    with torch.no_grad():
        data = env.rollout(12, policy=act, break_when_any_done=False)
    loss = ClipPPOLoss(actor, critic)
    loss.set_keys(
        reward=(group, "reward"),
        action=(group, "action"),
        sample_log_prob=(group, "sample_log_prob"),
        value=(group, "state_value"),
        done=(group, "done"),
        terminated=(group, "terminated"),
    )
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic)
    gae.set_keys(
        reward=(group, "reward"),
        value=(group, "state_value"),
        done=(group, "done"),
        terminated=(group, "terminated"),
    )
    with torch.no_grad():
        gae(data)
    out = loss(data)
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    total.backward()
    grads = [p.grad for p in loss.parameters() if p.requires_grad and p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads) and any(g.abs().sum() > 0 for g in grads)


def test_pettingzoo_env_runs_under_torchrl_pettingzoo_wrapper() -> None:
    """The info of every agent converts to tensors: numbers only, episode seeds within int64."""
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    pz = fireevac.parallel_env(max_steps=6)
    env = PettingZooWrapper(pz, return_state=True, categorical_actions=False)
    check_env_specs(env)
    env.set_seed(0)
    seeds = set()
    td = env.reset()
    for _ in range(30):  # five episodes, their seeds chained from the first
        td = env.rand_step(td)
        seeds.add(int(pz.sim.state.episode_seed[0]))
        td = env.step_mdp(td)
        if td["done"].any():
            td = env.reset()
    assert len(seeds) >= 4 and max(seeds) >= 2**63  # a seed past int64 as uint64 passed through

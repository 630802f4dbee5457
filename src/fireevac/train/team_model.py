"""The learned team of any size: a recurrent actor-critic over a permutation-equivariant encoding of the
rescuers and the sighted evacuees (``model.architecture = "team"``).

The paper's network (:class:`fireevac.train.model.ActorCritic`, ``"joint"``) reads the observation
vector as one flat list and gives the D joint action numbers from one head: its weights are tied to
one team, and nothing in it says that two LLRs are alike.  This one reads the same observation
(``fireevac.core.layout``'s records) as sets:

- one row per rescuer: its record (row, col, cos, sin), its kind (one-hot HLR / LLR) and its own part
  of the previous joint action (``r, theta, psi`` rescaled to [-1, 1], zero-padded for an HLR, zero at
  an episode start);
- one row per evacuee: its record (visible, row, col, cos, sin), all zero while unseen;
- per (rescuer, evacuee) pair the evacuee's offset from the rescuer (``RelativeFeatures``, the same six
  numbers as the joint network's, zero while unseen).

Each rescuer's token is an MLP of its row and of the mean, over the evacuees in view, of an MLP of the
pair (its row, the evacuee's row, their offset): what this rescuer sees of the sighted crowd.  The
tokens are pooled (mean and max), the evacuees in view pooled (mean of an MLP of their rows, and their
share), and together with the time and the grid CNN (the terrain channels when configured, the union
of the fields of view, the fire seen so far: channels that do not depend on the team size) they make
the LSTM's input, as in the joint network.  A head shared by the rescuers of one kind reads a
rescuer's token, the LSTM output and (``skip_connection``) the pooled encoding, and gives that
rescuer's ``loc, scale`` (2 numbers for an HLR: r, theta; 3 for an LLR: r, theta, psi); they are put
in the joint order of the layout.  The critic reads the LSTM output and the pooled encoding.

So permuting the rescuers of one kind (their records, fields of view and previous actions) permutes
their actions and leaves the value unchanged, and the number of weights does not depend on the team
size.  The module keeps :class:`~fireevac.train.model.ActorCritic`'s interface (``actor``, ``critic``,
``act``, ``evaluate``, ``actor_head`` and ``critic_head`` over the trunk output ``"embed"``,
``dist``), so the collector, the PPO loss, the imitation warm start and ``TrainedTeam`` use it
unchanged.  The trunk output is ``[LSTM output, encoder output (skip), the M tokens]``.
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict.nn import (
    TensorDictModuleBase,
)
from torch import nn

from fireevac.core.layout import (
    ACTION_COMPONENTS,
    EVACUEE_FIELDS,
    RESCUER_ACTION,
    RESCUER_KINDS,
    TERRAIN_CHANNELS,
    Layout,
)
from fireevac.train.model import (
    EMBED,
    OBS_GRID,
    OBS_VECTOR,
    PREV_ACTION,
    STATE_C,
    STATE_H,
    ActorCritic,
    ModelConfig,
    RecurrentCore,
    RecurrentTrunk,
    RelativeFeatures,
    _head,
    initial_scale_bias,
)


def rescuer_action_gather(rescuers: tuple[str, ...], action_size: int) -> torch.Tensor:
    """Indices that take, from a joint action with a zero appended (index ``action_size``), each rescuer's
    ``(r, theta, psi)`` (:data:`RESCUER_ACTION`; the pad where its kind has no such component), flattened
    rescuer by rescuer."""
    joint = {}
    o = 0
    for m, k in enumerate(rescuers):
        for c in ACTION_COMPONENTS[k]:
            joint[(m, RESCUER_ACTION.index(c))] = o
            o += 1
    if o != action_size:
        raise ValueError(f"rescuers {tuple(rescuers)} have {o} action numbers, the bounds {action_size}")
    slots = [(m, q) for m in range(len(rescuers)) for q in range(len(RESCUER_ACTION))]
    return torch.tensor([joint.get(slot, action_size) for slot in slots])


class TeamEncoder(nn.Module):
    """The set encoder (see the module docstring): ``(x [.., out_size], tokens [.., M, token_size])``."""

    memory_vector = 0
    """It reads no observation memory (``ModelConfig.memory`` is for the joint network)."""

    def __init__(self, team: Layout, grid_size: tuple[int, int], cfg: ModelConfig, action_size: int = 0):
        super().__init__()
        if not (len(cfg.cnn_channels) == len(cfg.cnn_kernels) == len(cfg.cnn_strides)) or not cfg.cnn_channels:
            raise ValueError("cnn_channels, cnn_kernels and cnn_strides must be non-empty and of equal length")
        H, W = grid_size
        self.layout = layout = team.obs
        rescuers = team.rescuers
        self.M, self.N = M, N = layout.n_rescuers, layout.n_evacuees
        if M < 1 or N < 1:
            raise ValueError(f"a team of {M} rescuers and {N} evacuees has no rescuer or no evacuee")
        # grid: terrain (optional), the union of the fields of view, the fire seen so far
        self.terrain = cfg.terrain_channels
        n_in = c_in = (TERRAIN_CHANNELS if self.terrain else 0) + 2
        layers: list[nn.Module] = []
        for c_out, k, s in zip(cfg.cnn_channels, cfg.cnn_kernels, cfg.cnn_strides, strict=True):
            layers += [nn.Conv2d(c_in, c_out, k, stride=s), nn.ReLU()]
            c_in = c_out
        self.cnn = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_flat = self.cnn(torch.zeros(1, n_in, H, W)).shape[-1]
        if n_flat == 0:
            raise ValueError(f"the convolutions reduce the {H}x{W} grid to nothing")
        self.grid_fc = nn.Sequential(nn.Linear(n_flat, cfg.cnn_out), nn.ReLU())
        # rows
        self.relative = RelativeFeatures(layout, grid_size) if cfg.relative_features else None
        pair_extra = self.relative.size // (M * N) if self.relative is not None else 0
        self.register_buffer(
            "kind", torch.tensor([[float(k == kind) for kind in RESCUER_KINDS] for k in rescuers])
        )  # [M, kinds]
        self.action_size = action_size if cfg.previous_action else 0
        if self.action_size:
            self.register_buffer("prev_gather", rescuer_action_gather(rescuers, action_size))
        r_in = layout.rescuer_stride + len(RESCUER_KINDS) + (len(RESCUER_ACTION) if self.action_size else 0)
        e_in = layout.evacuee_stride
        d = self.token_size = cfg.vector_hidden
        self.visible = EVACUEE_FIELDS.index("visible")
        self.rescuer_fc = nn.Sequential(nn.Linear(r_in, d), nn.ReLU())
        self.pair_fc = nn.Sequential(nn.Linear(r_in + e_in + pair_extra, d), nn.ReLU())
        self.token_fc = nn.Sequential(nn.Linear(2 * d, d), nn.ReLU())
        self.evacuee_fc = nn.Sequential(nn.Linear(e_in, d), nn.ReLU())
        self.global_fc = nn.Sequential(nn.Linear(1 + 3 * d + 1, cfg.vector_hidden), nn.ReLU())
        self.out_size = cfg.cnn_out + cfg.vector_hidden

    def forward(
        self, vector: torch.Tensor, grid: torch.Tensor, prev: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode a step (or ``[N, T]`` steps); ``prev`` is the previous joint action rescaled to [-1, 1]."""
        lead = vector.shape[:-1]
        M, N, layout = self.M, self.N, self.layout
        g = grid.reshape(-1, *grid.shape[-3:])
        fov = g[:, layout.fov_channels].amax(1, keepdim=True)
        fire = g[:, layout.fire_channel : layout.fire_channel + 1]
        parts = [g[:, layout.terrain_channels]] if self.terrain else []
        g = self.grid_fc(self.cnn(torch.cat([*parts, fov, fire], 1).float()))
        v = vector.reshape(-1, vector.shape[-1])
        n = v.shape[0]
        rows = [v[:, layout.rescuer_block].reshape(n, M, layout.rescuer_stride), self.kind.expand(n, M, -1)]
        if self.action_size:
            p = torch.cat([prev.reshape(n, self.action_size), v.new_zeros(n, 1)], -1)
            rows.append(p[:, self.prev_gather].reshape(n, M, len(RESCUER_ACTION)))
        r = torch.cat(rows, -1)  # [n, M, r_in]
        evac = v[:, layout.evacuee_block].reshape(n, N, layout.evacuee_stride)
        vis = evac[..., self.visible : self.visible + 1]  # [n, N, 1]
        pair = [r.unsqueeze(2).expand(n, M, N, r.shape[-1]), evac.unsqueeze(1).expand(n, M, N, evac.shape[-1])]
        if self.relative is not None:
            pair.append(self.relative(v).reshape(n, M, N, -1))
        count = vis.sum(1)  # [n, 1]: evacuees in view
        denom = count.clamp_min(1.0)
        seen = (self.pair_fc(torch.cat(pair, -1)) * vis.unsqueeze(1)).sum(2) / denom.unsqueeze(1)  # [n, M, d]
        tokens = self.token_fc(torch.cat([self.rescuer_fc(r), seen], -1))
        crowd = (self.evacuee_fc(evac) * vis).sum(1) / denom
        time = v[:, layout.time_index : layout.time_index + 1]
        pooled = torch.cat([time, tokens.mean(1), tokens.amax(1), crowd, count / N], -1)
        x = torch.cat([g, self.global_fc(pooled)], -1)
        return x.reshape(*lead, self.out_size), tokens.reshape(*lead, M, self.token_size)


class TeamTrunk(RecurrentTrunk):
    """The set encoder + the LSTM (``RecurrentTrunk``'s modes and keys); ``"embed"`` is the LSTM output,
    the encoder output (with the skip connection) and the M rescuer tokens, flattened."""

    def __init__(
        self, team: Layout, grid_size: tuple[int, int], cfg: ModelConfig, action_low: torch.Tensor,
        action_high: torch.Tensor,
    ):  # fmt: skip
        TensorDictModuleBase.__init__(self)
        low = torch.as_tensor(action_low, dtype=torch.float32)
        high = torch.as_tensor(action_high, dtype=torch.float32)
        self.encoder = TeamEncoder(team, grid_size, cfg, int(low.numel()))
        if self.encoder.action_size:
            self.register_buffer("prev_mid", (high + low) / 2)
            self.register_buffer("prev_half", (high - low) / 2)
        self.core = RecurrentCore(self.encoder.out_size, cfg.lstm_hidden, cfg.lstm_layers)
        self.skip = cfg.skip_connection
        self.global_size = cfg.lstm_hidden + (self.encoder.out_size if self.skip else 0)
        self.token_size = self.encoder.token_size
        self.embed_size = self.global_size + self.encoder.M * self.token_size
        self.in_keys = [OBS_VECTOR, OBS_GRID, "is_init", STATE_H, STATE_C, PREV_ACTION]
        self.out_keys = [EMBED, ("next", STATE_H), ("next", STATE_C)]

    def _embed(self, y: torch.Tensor, x: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        return torch.cat([y, x, tokens.flatten(-2)] if self.skip else [y, tokens.flatten(-2)], -1)

    def embed_step(self, vector, grid, is_init, h, c, prev, memory=None, hint=None):
        """One step of B environments: ``(embed, h1, c1)`` (see ``RecurrentTrunk.embed_step``; no
        observation memory, no scripted hint)."""
        x, tokens = self.encoder(vector, grid, self._previous_action(prev, is_init, vector))
        y, h1, c1 = self.core.step(x, is_init, h, c)
        return self._embed(y, x, tokens), h1, c1

    def embed_sequence(self, vector, grid, is_init, h0, c0, prev, memory=None, hint=None):
        """``embed [N, T, E]`` of N sequences of T steps (see ``RecurrentTrunk.embed_sequence``; no
        observation memory, no scripted hint)."""
        x, tokens = self.encoder(vector, grid, self._previous_action(prev, is_init, vector))
        y = self.core.sequence(x, is_init, h0, c0)
        return self._embed(y, x, tokens)


class TeamActorHead(nn.Module):
    """Per rescuer, the head of its kind over ``[its token, the trunk's global part]``; returns the raw
    ``[loc | scale]`` of the D joint action numbers in the layout's order (the joint head's output)."""

    def __init__(
        self, global_size: int, token_size: int, rescuers: tuple[str, ...], hidden: int, gain: float,
        every_kind: bool = False,
    ):  # fmt: skip
        """``every_kind``: a head for every kind of :data:`RESCUER_KINDS`, not only the team's, and the
        team's index buffers left out of the ``state_dict`` (weights that fit every team)."""
        super().__init__()
        self.global_size, self.token_size, self.M = global_size, token_size, len(rescuers)
        self.kinds = [k for k in RESCUER_KINDS if k in rescuers]
        self.heads = nn.ModuleDict(
            {
                k: _head(token_size + global_size, hidden, 2 * len(ACTION_COMPONENTS[k]), gain)
                for k in (RESCUER_KINDS if every_kind else self.kinds)
            }
        )
        persistent = not every_kind
        starts, o = [], 0
        for k in rescuers:
            starts.append(o)
            o += len(ACTION_COMPONENTS[k])
        grouped = []  # joint index of each number in the heads' order (kind by kind, rescuer by rescuer)
        for k in self.kinds:
            members = [m for m, kind in enumerate(rescuers) if kind == k]
            self.register_buffer(f"members_{k}", torch.tensor(members), persistent=persistent)
            grouped += [starts[m] + i for m in members for i in range(len(ACTION_COMPONENTS[k]))]
        self.register_buffer("order", torch.argsort(torch.tensor(grouped)), persistent=persistent)  # -> joint order

    def forward(self, embed: torch.Tensor) -> torch.Tensor:
        glob = embed[..., : self.global_size]
        tokens = embed[..., self.global_size :].unflatten(-1, (self.M, self.token_size))
        locs, scales = [], []
        for k in self.kinds:
            t = tokens.index_select(-2, getattr(self, f"members_{k}"))
            out = self.heads[k](torch.cat([t, glob.unsqueeze(-2).expand(*t.shape[:-1], self.global_size)], -1))
            n = len(ACTION_COMPONENTS[k])
            locs.append(out[..., :n].flatten(-2))
            scales.append(out[..., n:].flatten(-2))
        return torch.cat([torch.cat(locs, -1)[..., self.order], torch.cat(scales, -1)[..., self.order]], -1)


class _Leading(nn.Module):
    """The first ``n`` numbers of the last dimension (the critic reads the trunk's global part)."""

    def __init__(self, n: int):
        super().__init__()
        self.n = n

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., : self.n]


class TeamActorCritic(ActorCritic):
    """The team's recurrent actor-critic for any team (see the module docstring); ``ActorCritic``'s
    interface and methods (``act``, ``evaluate``, ``initial_state``), its own trunk and heads."""

    architecture = "team"
    """The ``model.architecture`` value of this class."""
    every_kind = False
    """A head for every rescuer kind and no team-specific entry in the ``state_dict`` (the generalist's)."""

    def __init__(self, layout: Layout, grid_size: tuple[int, int], cfg: ModelConfig | None = None):
        nn.Module.__init__(self)
        cfg = cfg or ModelConfig()
        if cfg.memory and self.architecture == "team":
            raise ValueError(
                "model.memory is an input of the joint and the generalist network only (model.architecture)"
            )
        self.cfg = cfg = dataclasses.replace(cfg, architecture=self.architecture)
        self.rescuers = rescuers = layout.rescuers
        low, high = self._set_shapes(layout, grid_size)
        self.trunk = self._make_trunk(layout, cfg, low, high)
        G = self.trunk.global_size
        self.actor_head = TeamActorHead(
            G, self.trunk.token_size, rescuers, cfg.head_hidden, gain=0.01, every_kind=self.every_kind
        )
        with torch.no_grad():
            for k in self.actor_head.kinds:
                n = len(ACTION_COMPONENTS[k])
                bias = self.actor_head.heads[k][-1].bias
                if cfg.init_scale != 1.0:
                    bias[n:] = initial_scale_bias(cfg.init_scale)
                if cfg.centre_actions:  # as ActorCritic: the deterministic action starts mid-bounds
                    m = rescuers.index(k)
                    start = sum(len(ACTION_COMPONENTS[kind]) for kind in rescuers[:m])
                    mid = ((high + low) / 2)[start : start + n].clamp(-0.99 * cfg.loc_bound, 0.99 * cfg.loc_bound)
                    bias[:n] = cfg.loc_bound * torch.atanh(-mid / cfg.loc_bound)
        self.critic_head = nn.Sequential(_Leading(G), *_head(G, cfg.head_hidden, 1, gain=1.0))
        self._wire(cfg)

    def _make_trunk(self, layout: Layout, cfg: ModelConfig, low: torch.Tensor, high: torch.Tensor) -> TeamTrunk:
        """The trunk of this network (the set encoder's and the LSTM)."""
        return TeamTrunk(layout, self.grid_size, cfg, low, high)


__all__ = [
    "TeamActorCritic",
    "TeamActorHead",
    "TeamEncoder",
    "TeamTrunk",
    "rescuer_action_gather",
]

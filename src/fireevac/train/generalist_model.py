"""The generalist: one recurrent actor-critic whose weights fit every map, team and crowd
(``model.architecture = "generalist"``, spec section 8, v3).

The joint and the team networks flatten a convolution of the whole grid into a linear layer, so their
weights fit one map size; the joint network's also fit one team and one crowd.  This one reads the same
observation (``fireevac.core.layout``'s records and grid channels) through operations whose weights do
not depend on H, W, M or N:

- **a crop around each rescuer**: the ``crop_size`` x ``crop_size`` cells centred on the rescuer, of the
  4 terrain channels, the union of the fields of view, the rescuer's own field of view, the fire seen so
  far (and, with ``model.memory``, the observation memory's last-sighting and staleness channels), plus
  a channel that is 1 on the map and 0 off it (cells off the map read as zero in every other channel);
  3x3 stride-2 convolutions of the widths ``cnn_channels`` and a linear layer give the crop's embedding;
- **a coarse global map**: the same map-wide channels pooled, average and maximum, to ``global_pool`` x
  ``global_pool`` cells whatever the map's size, then the same kind of convolutions and a linear layer
  (``cnn_out`` wide);
- **one token per rescuer**: an MLP of its kind (one-hot), heading, position scaled to [0, 1], offset
  from the team's centroid (cells / ``offset_scale``), its part of the previous action and, with
  ``model.scripted_hint``, its part of the scripted team's proposal for this step, with its
  crop's embedding and the mean and the maximum, over the evacuee tracks, of an MLP of the pair (its
  row, the track, the track's offset from it in cells / ``offset_scale``, its distance and bearing);
  then one self-attention layer over the tokens (``attention_heads``), with a residual;
- **one track per evacuee**: its record of this step (visible, heading) and, with ``model.memory``,
  whether it was ever seen this episode, the time since and the last sighting's position (the
  observation memory, computed from the observations only); without the memory a track is the record
  of this step.  The tracks are pooled (a mean over the seen ones), so the network is invariant to
  the evacuees' order and count.

The LSTM's input is the global map's embedding and an MLP of the time, the tokens' mean and maximum,
the pooled tracks and the shares of the crowd in view and seen.  As in the team network, a head shared
by the rescuers of one kind (one per kind of :data:`~fireevac.core.layout.RESCUER_KINDS`, whatever kinds
the team has) reads a rescuer's token and the global part (LSTM output and, with ``skip_connection``,
the encoder output) and gives its ``loc, scale``; the critic reads the global part (with
``model.privileged_critic``, also a fixed-size summary of the true state, ``fireevac.train.critic_state``:
a training-only input, never the actor's).

With ``model.scripted_hint`` the policy is a residual over the scripted team (``fireevac.train.hint``):
each action number's pre-tanh location is ``atanh`` of the proposal (clamped ``hint_eps`` inside
[-1, 1]) plus the squashed head output, and the location rows of every head's last layer start at zero,
so the untrained network's deterministic action is the scripted team's.  The proposal is computed from
the observations only (the scripted team's particle filter run on what the team saw).

So permuting the rescuers of one kind permutes their actions and leaves the value unchanged, permuting
the evacuees changes nothing, and the ``state_dict`` holds no entry whose shape depends on the world: a
network built for one map, team and crowd loads into one built for another
(:func:`fireevac.train.policy.model_for_sim`), and one instance acts on grids of any size (it reads H
and W from the grid; with ``model.memory`` the memory is sized for the map it was built for).  The
module keeps :class:`~fireevac.train.model.ActorCritic`'s interface, so the collector, the PPO loss,
the checkpoints and ``TrainedTeam`` use it unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

from fireevac.core.layout import (
    ACTION_COMPONENTS,
    EVACUEE_FIELDS,
    RESCUER_ACTION,
    RESCUER_FIELDS,
    RESCUER_KINDS,
    TERRAIN_CHANNELS,
    Layout,
    record_slice,
)
from fireevac.train.critic_state import CRITIC_STATE_SIZE
from fireevac.train.memory import EVACUEE_MEMORY_FIELDS, MEMORY_CHANNELS, memory_vector_size
from fireevac.train.model import (
    CRITIC_STATE,
    EMBED,
    HINT,
    MEMORY_GRID,
    MEMORY_VECTOR,
    OBS_GRID,
    OBS_VECTOR,
    PREV_ACTION,
    STATE_C,
    STATE_H,
    ModelConfig,
    RecurrentCore,
    _head,
)
from fireevac.train.team_model import TeamActorCritic, TeamTrunk, rescuer_action_gather

TRACK_SIZE = 5
"""Numbers of one evacuee track: visible now, seen this episode, time since the sighting, heading."""
PAIR_SIZE = 5
"""Numbers of one rescuer-track offset: row and column offset and distance (cells / offset_scale), bearing."""


def _convolutions(c_in: int, widths: tuple[int, ...]) -> nn.Sequential:
    """3x3 stride-2 convolutions (padding 1) of the given widths, each with a ReLU, then a flatten."""
    layers: list[nn.Module] = []
    for c_out in widths:
        layers += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), nn.ReLU()]
        c_in = c_out
    return nn.Sequential(*layers, nn.Flatten())


def _flat_size(cnn: nn.Module, channels: int, side: int) -> int:
    with torch.no_grad():
        return int(cnn(torch.zeros(1, channels, side, side)).shape[-1])


class GeneralistEncoder(nn.Module):
    """The size-free encoder (see the module docstring) for the team of ``team``:
    ``(x [.., out_size], tokens [.., M, token_size])``."""

    def __init__(self, team: Layout, cfg: ModelConfig, action_size: int = 0):
        super().__init__()
        self.layout = layout = team.obs
        self.M, self.N = M, N = layout.n_rescuers, layout.n_evacuees
        if M < 1 or N < 1:
            raise ValueError(f"a team of {M} rescuers and {N} evacuees has no rescuer or no evacuee")
        if cfg.crop_size % 2 != 1:
            raise ValueError(f"model.crop_size must be odd (a crop centred on the rescuer), got {cfg.crop_size}")
        if cfg.vector_hidden % cfg.attention_heads:
            raise ValueError(
                f"model.attention_heads ({cfg.attention_heads}) must divide model.vector_hidden ({cfg.vector_hidden})"
            )
        if not cfg.cnn_channels:
            raise ValueError("cnn_channels must be non-empty")
        self.crop, self.pool, self.scale = cfg.crop_size, cfg.global_pool, float(cfg.offset_scale)
        self.memory_vector = memory_vector_size(M, N) if cfg.memory else 0
        mem = MEMORY_CHANNELS if cfg.memory else 0
        self.shared_channels = shared = TERRAIN_CHANNELS + 2 + mem  # terrain, fields of view, fire, memory
        crop_in = shared + 2  # + own field of view, on the map
        widths = tuple(cfg.cnn_channels)
        self.crop_cnn = _convolutions(crop_in, widths)
        d = self.token_size = cfg.vector_hidden
        self.crop_fc = nn.Sequential(nn.Linear(_flat_size(self.crop_cnn, crop_in, self.crop), d), nn.ReLU())
        self.map_cnn = _convolutions(2 * shared, widths)
        self.map_fc = nn.Sequential(nn.Linear(_flat_size(self.map_cnn, 2 * shared, self.pool), cfg.cnn_out), nn.ReLU())
        self.register_buffer(
            "kind",
            torch.tensor([[float(k == kind) for kind in RESCUER_KINDS] for k in team.rescuers]),
            persistent=False,
        )  # [M, kinds]
        self.action_size = action_size if cfg.previous_action else 0
        if self.action_size:
            self.register_buffer("prev_gather", rescuer_action_gather(team.rescuers, action_size), persistent=False)
        self.hint_size = action_size if cfg.scripted_hint else 0
        if self.hint_size:
            self.register_buffer("hint_gather", rescuer_action_gather(team.rescuers, action_size), persistent=False)
        r_in = len(RESCUER_KINDS) + 2 + 2 + 2 + (len(RESCUER_ACTION) if self.action_size else 0)
        r_in += len(RESCUER_ACTION) if self.hint_size else 0
        self.rescuer_fc = nn.Sequential(nn.Linear(r_in, d), nn.ReLU())
        self.pair_fc = nn.Sequential(nn.Linear(r_in + TRACK_SIZE + PAIR_SIZE, d), nn.ReLU())
        self.token_fc = nn.Sequential(nn.Linear(4 * d, d), nn.ReLU())
        self.attention = nn.MultiheadAttention(d, cfg.attention_heads, batch_first=True)
        self.evacuee_fc = nn.Sequential(nn.Linear(TRACK_SIZE + 2, d), nn.ReLU())
        self.global_fc = nn.Sequential(nn.Linear(1 + 3 * d + 2, cfg.vector_hidden), nn.ReLU())
        self.out_size = cfg.cnn_out + cfg.vector_hidden
        self.position = record_slice(RESCUER_FIELDS, "row", "col")
        self.heading = record_slice(RESCUER_FIELDS, "cos", "sin")
        self.visible = EVACUEE_FIELDS.index("visible")
        self.evacuee_position = record_slice(EVACUEE_FIELDS, "row", "col")
        self.evacuee_heading = record_slice(EVACUEE_FIELDS, "cos", "sin")

    def forward(
        self,
        vector: torch.Tensor,
        grid: torch.Tensor,
        prev: torch.Tensor | None = None,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        hint: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode a step (or ``[N, T]`` steps) of observations on a map of any size; ``prev`` is the previous
        joint action rescaled to [-1, 1], ``memory`` the observation memory's ``(vector, grid)`` features
        (needed with ``model.memory``), ``hint`` the scripted team's proposal rescaled to [-1, 1] (needed
        with ``model.scripted_hint``)."""
        lead = vector.shape[:-1]
        M, N, layout = self.M, self.N, self.layout
        g = grid.reshape(-1, *grid.shape[-3:])  # uint8 [n, C, H, W]
        n, H, W = g.shape[0], g.shape[-2], g.shape[-1]
        v = vector.reshape(n, vector.shape[-1])
        mem_grid = None
        if self.memory_vector:
            if memory is None:
                raise ValueError("this network reads the observation memory (model.memory): pass its features")
            mem_vector = memory[0].reshape(n, -1)
            mem_grid = memory[1].reshape(n, MEMORY_CHANNELS, H, W)
        fov, fire = layout.fov_channels, layout.fire_channel
        # the coarse global map
        parts = [g[:, layout.terrain_channels], g[:, fov].amax(1, keepdim=True), g[:, fire : fire + 1]]
        shared = torch.cat(parts, 1).float()
        if mem_grid is not None:
            shared = torch.cat([shared, mem_grid.float()], 1)
        pooled = torch.cat([F.adaptive_avg_pool2d(shared, self.pool), F.adaptive_max_pool2d(shared, self.pool)], 1)
        world = self.map_fc(self.map_cnn(pooled))
        # the crops: gathered cell by cell from the channels-last grid, zero off the map
        span = v.new_tensor([max(H - 1, 1), max(W - 1, 1)])
        resc = v[:, layout.rescuer_block].reshape(n, M, layout.rescuer_stride)
        cells = (resc[..., self.position] * span).round()  # [n, M, 2]
        S, half = self.crop, self.crop // 2
        offsets = torch.arange(S, device=v.device) - half
        rows = cells[..., 0:1].long() + offsets  # [n, M, S]
        cols = cells[..., 1:2].long() + offsets
        on_map = (((rows >= 0) & (rows < H)).unsqueeze(-1) & ((cols >= 0) & (cols < W)).unsqueeze(-2)).unsqueeze(-1)
        b = torch.arange(n, device=v.device).view(n, 1, 1, 1)
        r_idx, c_idx = rows.clamp(0, H - 1).unsqueeze(-1), cols.clamp(0, W - 1).unsqueeze(-2)
        raw = g.permute(0, 2, 3, 1)[b, r_idx, c_idx]  # [n, M, S, S, C]
        fovs = raw[..., fov]  # [n, M, S, S, M]: every rescuer's field of view in rescuer m's crop
        own = torch.diagonal(fovs, dim1=1, dim2=4).permute(0, 3, 1, 2).unsqueeze(-1)  # [n, M, S, S, 1]
        crop = [raw[..., layout.terrain_channels], fovs.amax(-1, keepdim=True), own, raw[..., fire : fire + 1]]
        crop = torch.cat(crop, -1).float()
        if mem_grid is not None:
            crop = torch.cat([crop, mem_grid.permute(0, 2, 3, 1)[b, r_idx, c_idx].float()], -1)
        crop = torch.cat([crop * on_map, on_map.float()], -1)  # [n, M, S, S, crop_in]
        crop = self.crop_fc(self.crop_cnn(crop.reshape(n * M, S, S, -1).permute(0, 3, 1, 2))).reshape(n, M, -1)
        # the rescuers' rows
        centroid = cells.mean(1, keepdim=True)
        rows_in = [self.kind.expand(n, M, -1), resc[..., self.heading], resc[..., self.position],
                   (cells - centroid) / self.scale]  # fmt: skip
        if self.action_size:
            p = torch.cat([prev.reshape(n, self.action_size), v.new_zeros(n, 1)], -1)
            rows_in.append(p[:, self.prev_gather].reshape(n, M, len(RESCUER_ACTION)))
        if self.hint_size:
            if hint is None:
                raise ValueError("this network reads the scripted team's proposal (model.scripted_hint): pass it")
            q = torch.cat([hint.reshape(n, self.hint_size), v.new_zeros(n, 1)], -1)
            rows_in.append(q[:, self.hint_gather].reshape(n, M, len(RESCUER_ACTION)))
        r = torch.cat(rows_in, -1)  # [n, M, r_in]
        # the evacuee tracks
        evac = v[:, layout.evacuee_block].reshape(n, N, layout.evacuee_stride)
        vis = evac[..., self.visible]  # [n, N]
        where = evac[..., self.evacuee_position] * span  # cells
        if self.memory_vector:
            track = mem_vector[:, : len(EVACUEE_MEMORY_FIELDS) * N].reshape(n, N, len(EVACUEE_MEMORY_FIELDS))
            seen = track[..., EVACUEE_MEMORY_FIELDS.index("seen")]
            since = track[..., EVACUEE_MEMORY_FIELDS.index("since")]
            last = track[..., record_slice(EVACUEE_MEMORY_FIELDS, "row", "col")] * span
            where = torch.where(vis.unsqueeze(-1) > 0.5, where, last)
            seen = torch.maximum(seen, vis)
        else:
            seen, since = vis, torch.zeros_like(vis)
        tracks = torch.cat([vis.unsqueeze(-1), seen.unsqueeze(-1), since.unsqueeze(-1),
                            evac[..., self.evacuee_heading]], -1)  # fmt: skip  # [n, N, TRACK_SIZE]
        d = (where.unsqueeze(1) - cells.unsqueeze(2)) * seen.view(n, 1, N, 1)  # [n, M, N, 2]
        dist = d.norm(dim=-1, keepdim=True)
        bearing = torch.cat([d[..., 1:2], -d[..., 0:1]], -1) / dist.clamp_min(1e-6)  # (cos, sin): x east, y north
        pair = torch.cat([r.unsqueeze(2).expand(n, M, N, r.shape[-1]), tracks.unsqueeze(1).expand(n, M, N, TRACK_SIZE),
                          d / self.scale, dist / self.scale, bearing], -1)  # fmt: skip
        weight = seen.view(n, 1, N, 1)
        count = seen.sum(1, keepdim=True)  # [n, 1]
        denom = count.clamp_min(1.0)
        per_pair = self.pair_fc(pair) * weight
        near = per_pair.sum(2) / denom.unsqueeze(1)  # [n, M, d]
        tokens = self.token_fc(torch.cat([self.rescuer_fc(r), crop, near, per_pair.amax(2)], -1))
        tokens = tokens + self.attention(tokens, tokens, tokens, need_weights=False)[0]
        crowd_in = torch.cat([tracks, where / span * seen.unsqueeze(-1)], -1)
        crowd = (self.evacuee_fc(crowd_in) * seen.unsqueeze(-1)).sum(1) / denom
        time = v[:, layout.time_index : layout.time_index + 1]
        summary = [time, tokens.mean(1), tokens.amax(1), crowd, vis.mean(1, keepdim=True), count / N]
        x = torch.cat([world, self.global_fc(torch.cat(summary, -1))], -1)
        return x.reshape(*lead, self.out_size), tokens.reshape(*lead, M, self.token_size)


class GeneralistTrunk(TeamTrunk):
    """The size-free encoder + the LSTM (``TeamTrunk``'s modes, keys and embedding, and the observation
    memory's keys with ``model.memory``)."""

    def __init__(self, team: Layout, cfg: ModelConfig, action_low: torch.Tensor, action_high: torch.Tensor):
        TensorDictModuleBase.__init__(self)
        low = torch.as_tensor(action_low, dtype=torch.float32)
        high = torch.as_tensor(action_high, dtype=torch.float32)
        self.encoder = GeneralistEncoder(team, cfg, int(low.numel()))
        if self.encoder.action_size:  # the team's bounds: not part of the weights
            self.register_buffer("prev_mid", (high + low) / 2, persistent=False)
            self.register_buffer("prev_half", (high - low) / 2, persistent=False)
        if self.encoder.hint_size:  # rescales the scripted proposal as the previous action
            self.register_buffer("hint_mid", (high + low) / 2, persistent=False)
            self.register_buffer("hint_half", (high - low) / 2, persistent=False)
        self.core = RecurrentCore(self.encoder.out_size, cfg.lstm_hidden, cfg.lstm_layers)
        self.skip = cfg.skip_connection
        self.global_size = cfg.lstm_hidden + (self.encoder.out_size if self.skip else 0)
        self.token_size = self.encoder.token_size
        self.embed_size = self.global_size + self.encoder.M * self.token_size
        self.in_keys = [OBS_VECTOR, OBS_GRID, "is_init", STATE_H, STATE_C, PREV_ACTION]
        if self.encoder.memory_vector:
            self.in_keys += [MEMORY_VECTOR, MEMORY_GRID]
        if self.encoder.hint_size:
            self.in_keys += [HINT]
        self.out_keys = [EMBED, ("next", STATE_H), ("next", STATE_C)]

    def embed_step(self, vector, grid, is_init, h, c, prev, memory=None, hint=None):
        """One step of B environments: ``(embed, h1, c1)`` (see ``RecurrentTrunk.embed_step``)."""
        x, tokens = self.encoder(vector, grid, self._previous_action(prev, is_init, vector), memory, self._hint(hint))
        y, h1, c1 = self.core.step(x, is_init, h, c)
        return self._embed(y, x, tokens), h1, c1

    def embed_sequence(self, vector, grid, is_init, h0, c0, prev, memory=None, hint=None):
        """``embed [N, T, E]`` of N sequences of T steps (see ``RecurrentTrunk.embed_sequence``)."""
        x, tokens = self.encoder(vector, grid, self._previous_action(prev, is_init, vector), memory, self._hint(hint))
        y = self.core.sequence(x, is_init, h0, c0)
        return self._embed(y, x, tokens)

    def _hint(self, hint: torch.Tensor | None) -> torch.Tensor | None:
        """The scripted proposal (physical units) rescaled to [-1, 1] by the bounds; None passes through."""
        if hint is None or not self.encoder.hint_size:
            return None
        return ((hint - self.hint_mid) / self.hint_half).clamp(-1.0, 1.0)


class PrivilegedCriticHead(nn.Module):
    """The critic of ``model.privileged_critic``: the head over ``[the trunk's global part (the first
    ``global_size`` numbers of the embedding), an MLP of the true-state summary]``
    (``fireevac.train.critic_state``)."""

    reads_critic_state = True

    def __init__(self, global_size: int, hidden: int):
        super().__init__()
        self.global_size = global_size
        self.state_fc = nn.Sequential(nn.Linear(CRITIC_STATE_SIZE, hidden), nn.ReLU())
        self.head = _head(global_size + hidden, hidden, 1, gain=1.0)

    def forward(self, embed: torch.Tensor, critic_state: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([embed[..., : self.global_size], self.state_fc(critic_state)], -1))


class GeneralistActorCritic(TeamActorCritic):
    """The generalist recurrent actor-critic (see the module docstring), built for the team of ``layout``
    on maps of ``grid_size`` (the shapes ``TrainedTeam`` checks and the observation memory's size; the
    weights fit any).  Its ``state_dict`` holds the team's action bounds, as every network's, but loading
    one keeps the network's own."""

    architecture = "generalist"
    every_kind = True

    def __init__(self, layout: Layout, grid_size: tuple[int, int], cfg: ModelConfig | None = None):
        super().__init__(layout, grid_size, cfg)
        if self.cfg.scripted_hint:  # the residual starts at zero: the deterministic policy is the scripted team
            with torch.no_grad():
                for k, head in self.actor_head.heads.items():
                    n = len(ACTION_COMPONENTS[k])
                    head[-1].weight[:n].zero_()
                    head[-1].bias[:n].zero_()
        if self.cfg.privileged_critic:
            self.critic_head = PrivilegedCriticHead(self.trunk.global_size, self.cfg.head_hidden)
            self.critic = TensorDictModule(self.critic_head, in_keys=[EMBED, CRITIC_STATE], out_keys=["state_value"])

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """``nn.Module.load_state_dict``, but the action bounds stay this network's (its simulation's): a
        checkpoint's are those of the team it was trained with (the rest of its weights fit any team)."""
        state = dict(state_dict)
        for name in ("action_low", "action_high"):
            if name in state:
                state[name] = getattr(self, name)
        return super().load_state_dict(state, strict=strict, assign=assign)

    def _make_trunk(self, layout: Layout, cfg: ModelConfig, low: torch.Tensor, high: torch.Tensor) -> GeneralistTrunk:
        return GeneralistTrunk(layout, cfg, low, high)


__all__ = ["GeneralistActorCritic", "GeneralistEncoder", "GeneralistTrunk", "PrivilegedCriticHead"]

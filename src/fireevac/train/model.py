"""The centralized recurrent actor-critic of the rescuer team (spec section 8, paper Appendix A).

One network acts for both rescuers: a small convolutional net over the grid
channels and an MLP over the vector part feed an LSTM that encodes the
observation and action history (v2 of the spec: the previous joint action
``prev_action`` is an input, zero at an episode start); an actor head gives a Tanh-Normal over the D = 5 joint
action numbers (HLR r, theta; LLR r, theta, psi) rescaled to the action
bounds, and a critic head gives the state value.

The recurrent state is reset with each environment's *pre-step* done flag
``is_init`` (True on the first observation of an episode).  The trunk runs in
two modes, chosen by the TensorDict's batch dimensions:

- ``[B]``: one step of B environments (collection, evaluation); the state is
  read from ``recurrent_state_h/c`` (zeroed where ``is_init``) and the next
  state written to ``("next", "recurrent_state_h/c")``;
- ``[N, T]``: N sequences of T steps (the PPO update); the state stored at
  the first step of each row is the initial state, and every ``is_init``
  inside a row starts a new episode from zeros (split and padded so that one
  ``nn.LSTM`` call covers all segments).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    InteractionType,
    NormalParamExtractor,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
)
from torch import nn
from torchrl.modules import TanhNormal

from fireevac.core.layout import ACTION_COMPONENTS, TERRAIN_CHANNELS, Layout, ObservationLayout
from fireevac.train.distribution import SquashedNormal
from fireevac.train.features import RelativeFeatures
from fireevac.train.memory import MEMORY_CHANNELS, ObservationMemory, memory_vector_size

OBS_VECTOR = ("observation", "vector")
"""Key of the flat observation vector."""
OBS_GRID = ("observation", "grid")
"""Key of the grid observation (channels x H x W)."""
STATE_H, STATE_C = "recurrent_state_h", "recurrent_state_c"
"""Keys of the LSTM state fed to a step (shape ``[B, layers, hidden]``)."""
PREV_ACTION = "prev_action"
"""Key of the previous joint action ``a_{t-1}`` (physical units, ``[B, D]``; spec section 8, v2).  It
travels like the LSTM state: the collector and ``TrainedTeam`` feed the last action taken, and the
trunk zeroes it where ``is_init`` (and when the key is absent)."""
OBS_AGE = ("observation", "age")
"""Key of the age of the teammates' data in the controller's view (``Sim.controller_age``: ``min(1, age /
horizon)`` per rescuer, ``[B, M]``; only with ``ModelConfig.teammate_age``)."""
MEMORY_VECTOR, MEMORY_GRID = "memory_vector", "memory_grid"
"""Keys of the observation memory's features (``fireevac.train.memory``; only with ``ModelConfig.memory``)."""
HINT = "scripted_hint"
"""Key of the scripted team's proposal for the step (physical units, ``[B, D]``; only with
``ModelConfig.scripted_hint``, ``fireevac.train.hint``): the network rescales it to [-1, 1] by the bounds, as
the previous action."""
CRITIC_STATE = "critic_state"
"""Key of the privileged critic's summary of the true state (``[B, K]``, ``fireevac.train.critic_state``; only
with ``ModelConfig.privileged_critic``, and only in training)."""

EMBED = "embed"
"""Key of the trunk output (LSTM output, and the encoder output with the skip connection) that the
actor and critic heads share."""


@dataclass
class ModelConfig:
    """Sizes of the recurrent actor-critic (all configurable, spec section 8)."""

    previous_action: bool = True
    """Feed the previous joint action (rescaled to [-1, 1], zero at an episode start) to the vector MLP
    (spec section 8, v2: the paper's history is observations and actions).  Checkpoints written before
    it existed load with False."""
    relative_features: bool = True
    """Append to the vector, per rescuer and evacuee, the evacuee's offset from the rescuer in polar and
    Cartesian form (zero while it is unseen).  A fixed function of the observation vector that saves the
    network learning atan2 from normalised coordinates."""
    terrain_channels: bool = False
    """Feed the 4 static terrain channels (Types I..IV) to the CNN.  On one map they are the same in
    every observation, so they carry no information and only cost compute; off by default."""
    cnn_channels: tuple[int, ...] = (8,)
    """Output channels of each convolution over the grid (the generalist network: the widths of its 3x3
    stride-2 convolutions of the crops and of the pooled global map, which ignore the kernels and strides
    below)."""
    cnn_kernels: tuple[int, ...] = (5,)
    """Kernel size of each convolution."""
    cnn_strides: tuple[int, ...] = (5,)
    """Stride of each convolution (a first stride equal to the kernel cuts the map into patches)."""
    cnn_out: int = 64
    """Width of the linear layer after the flattened convolution output."""
    vector_hidden: int = 64
    """Width of the MLP over the observation vector."""
    lstm_hidden: int = 64
    """Hidden size of the LSTM."""
    lstm_layers: int = 1
    """Number of stacked LSTM layers."""
    skip_connection: bool = True
    """Feed the heads the encoder output of the current step next to the LSTM output, so reactive
    control (steer at a visible evacuee) need not pass through the recurrent state."""
    head_hidden: int = 64
    """Width of the hidden layer of the actor and of the critic head."""
    loc_bound: float = 5.0
    """The Normal's mean is squashed into (-loc_bound, loc_bound) before the tanh, so that actions stay
    off the saturated ends where log-probabilities cannot be recomputed accurately in float32."""
    scale_min: float = 1e-3
    """Lower bound of the Normal's scale before the tanh, keeps log-probs finite."""
    scale_max: float | None = None
    """Upper bound of the Normal's scale before the tanh (None: none, the paper's policy).  Training's noise
    anneal (``TrainConfig.noise_anneal_start``) lowers it batch by batch, and a checkpoint records the
    value of its batch, so that a sampled evaluation draws the noise the policy was trained with."""
    centre_actions: bool = False
    """Initialise the actor head's location bias so that the untrained network's deterministic action is
    the middle of every bound (r = R / 2, angles 0).  TorchRL's ``TanhNormal`` adds the middle of the bounds
    to the location before the tanh, so without this r starts at tanh(3): saturated, r = 5.98 of 6 whatever
    the input, with 1 % of the gradient of the tanh's centre (docs/training.md, "From scratch").  Only the
    initialisation: a loaded checkpoint keeps its weights."""
    init_scale: float = 1.0
    """The Normal's scale before the tanh of the untrained network (its head's bias is set so that a zero
    input gives it); 1.0 is TorchRL's ``biased_softplus_1.0`` default.  Only the initialisation: a loaded
    checkpoint keeps its weights."""
    memory: bool = False
    """Add the observation memory (``fireevac.train.memory``: where each evacuee was last seen and how long
    ago every cell was last in a field of view, computed from the observations only) to the encoder's
    input: 2 grid channels and a vector.  Off by default (the paper's input); docs/training.md, "From
    scratch"."""
    teammate_age: bool = False
    """Feed the vector MLP the age of each teammate's data in the view the policy acts on (spec section
    9: ``Sim.controller_age``, ``min(1, age / horizon)`` per rescuer, 0 for fresh data and in the perfect
    world), so that it can tell stale teammate data from fresh.  Off by default (shipped checkpoints,
    written before it existed, load with it off and act as they did); only the joint network
    (``architecture = "joint"``)."""
    memory_horizon: float = 50.0
    """Steps after which the memory's staleness of an unviewed cell, and the time since a sighting, saturate at 1."""
    memory_spread: float = 0.5
    """Growth, cells per step since the sighting, of the width of the memory's last-sighting blob (the
    evacuee walks at most one cell per step)."""
    architecture: str = "auto"
    """"joint": this module's ``ActorCritic``, one head over the whole joint action (the paper's network);
    "team": ``fireevac.train.team_model.TeamActorCritic``, a head shared by the rescuers of one kind over a
    permutation-equivariant encoding of the rescuers and the sighted evacuees (any team); "generalist":
    ``fireevac.train.generalist_model.GeneralistActorCritic``, whose weights depend on neither the map's
    size nor the team's nor the crowd's (egocentric crops, a pooled global map, sets of rescuers and
    evacuee tracks); "auto": "joint" for the default team (1 HLR + 1 LLR, 1 evacuee), "team" for any
    other.  A run records the resolved value; checkpoints written before it existed load as "joint"."""
    crop_size: int = 11
    """Side, in cells, of the square egocentric crop of the grid around each rescuer that the generalist
    network reads (odd; cells off the map read as outside).  Only ``architecture = "generalist"``."""
    global_pool: int = 8
    """Side of the coarse global map the generalist network pools the whole grid to (average and maximum
    pooling), whatever the map's size.  Only ``architecture = "generalist"``."""
    offset_scale: float = 16.0
    """Cells per unit of the generalist network's rescuer-evacuee and rescuer-team offsets: a fixed
    scale, so that a distance means the same on every map.  Only ``architecture = "generalist"``."""
    attention_heads: int = 4
    """Heads of the generalist network's self-attention over the rescuer tokens (a divisor of
    ``vector_hidden``).  Only ``architecture = "generalist"``."""
    scripted_hint: bool = False
    """A residual policy over the scripted team (``fireevac.train.hint``): each step a ``ScriptedTeam`` run
    on the same observations and ``first`` flags proposes a joint action, which every rescuer's token reads
    (its part, rescaled to [-1, 1] by the bounds) and which is the origin of the pre-tanh location: ``loc =
    atanh(clamp(proposal, hint_eps)) + loc_bound * tanh(head / loc_bound)``, the head's location outputs
    starting at zero; the deterministic action is the proposal moved by what the residual moves the squashed
    location (``SquashedNormal.deterministic``), so the untrained deterministic policy is the scripted team,
    action for action.  The scripted team reads the observations only, so its proposal is a belief a
    deployed team has, not hidden state.  Off by default; only ``architecture = "generalist"``.  Checkpoints
    written before it existed load with False."""
    privileged_critic: bool = False
    """The critic also reads a fixed-size summary of the true state (``fireevac.train.critic_state``: where
    the evacuees really are, their distances to the rescuers and goals, their panic, the fire around them,
    the crowd's modes), through an MLP whose output joins the trunk's global part before the critic head.
    Training only: the actor reads the observations as always, and a network acting without that input
    (``TrainedTeam``, deployment) gives no value.  Off by default; only ``architecture = "generalist"``."""
    hint_eps: float = 1e-3
    """The scripted proposal is clamped to [-1 + hint_eps, 1 - hint_eps] before its atanh (an action on a
    bound, as the HLR's full-radius flight, has an infinite pre-image)."""
    pinned_actions: tuple[str, ...] = ()
    """Action components the residual policy (``scripted_hint``) leaves at the scripted proposal, as
    ``"kind.component"`` (``"llr.psi"``: every LLR's camera angle; the kinds and components of
    ``fireevac.core.layout.ACTION_COMPONENTS``): their residual is held at zero, the action sampled in
    training and the deterministic one are the proposal itself, and they add nothing to the
    log-probability, the entropy or the residual penalty, so PPO moves only the other numbers (the lean
    path of ``fireevac.train.distribution``; the TorchRL form, ``ActorCritic.actor``, which the imitation
    fit reads, holds their location but not their draw).  Not a weight: a network trained with any
    setting loads with any other.  Empty by default."""


class GridVectorEncoder(nn.Module):
    """CNN over the grid + MLP over the vector, concatenated (input of the LSTM), for observations of
    ``layout`` on a map of ``grid_size`` (H, W) cells."""

    def __init__(self, layout: ObservationLayout, grid_size: tuple[int, int], cfg: ModelConfig, action_size: int = 0):
        super().__init__()
        vector_size, grid_shape = layout.vector_size, (layout.grid_channels, *grid_size)
        if not (len(cfg.cnn_channels) == len(cfg.cnn_kernels) == len(cfg.cnn_strides)) or not cfg.cnn_channels:
            raise ValueError("cnn_channels, cnn_kernels and cnn_strides must be non-empty and of equal length")
        layers: list[nn.Module] = []
        self.first_channel = 0 if cfg.terrain_channels else TERRAIN_CHANNELS
        self.memory_vector = 0
        if cfg.memory:
            self.memory_vector = memory_vector_size(layout.n_rescuers, layout.n_evacuees)
        c_in = n_in = grid_shape[0] - self.first_channel + (MEMORY_CHANNELS if cfg.memory else 0)
        if n_in < 1:
            raise ValueError(f"the grid has {grid_shape[0]} channels, none left after the terrain channels")
        for c_out, k, s in zip(cfg.cnn_channels, cfg.cnn_kernels, cfg.cnn_strides, strict=True):
            layers += [nn.Conv2d(c_in, c_out, k, stride=s), nn.ReLU()]
            c_in = c_out
        self.cnn = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_flat = self.cnn(torch.zeros(1, n_in, *grid_shape[1:])).shape[-1]
        if n_flat == 0:
            raise ValueError(f"the convolutions reduce the {grid_shape[1]}x{grid_shape[2]} grid to nothing")
        self.grid_fc = nn.Sequential(nn.Linear(n_flat, cfg.cnn_out), nn.ReLU())
        self.relative = RelativeFeatures(layout, grid_size) if cfg.relative_features else None
        self.action_size = action_size if cfg.previous_action else 0
        n_vec = vector_size + (self.relative.size if self.relative is not None else 0) + self.action_size
        n_vec += self.memory_vector
        self.age_size = layout.n_rescuers if cfg.teammate_age else 0
        n_vec += self.age_size
        self.vec_fc = nn.Sequential(nn.Linear(n_vec, cfg.vector_hidden), nn.ReLU())
        self.out_size = cfg.cnn_out + cfg.vector_hidden
        self.cnn_channels = n_in
        self.vector_in = n_vec

    def cnn_input(self, grid: torch.Tensor, memory_grid: torch.Tensor | None = None) -> torch.Tensor:
        """What the CNN reads, ``float32 [..., cnn_channels, H, W]``, from raw uint8 grids ``[..., C, H, W]``
        (and the observation memory's grid channels when the network reads them).  ``forward`` takes this
        in place of the raw grid: the PPO update converts a batch once instead of in every pass.  The two
        forms cannot be confused: where ``cnn_channels`` equals ``C`` they are the same numbers."""
        g = grid[..., self.first_channel :, :, :].float()
        if self.memory_vector:
            if memory_grid is None:
                raise ValueError("this network reads the observation memory (model.memory): pass its grid")
            g = torch.cat([g, memory_grid.reshape(*grid.shape[:-3], MEMORY_CHANNELS, *grid.shape[-2:])], -3)
        return g

    def vector_input(
        self,
        vector: torch.Tensor,
        prev: torch.Tensor | None = None,
        memory_vector: torch.Tensor | None = None,
        age: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """What the vector MLP reads, ``[..., vector_in]``: the observation vector, its relative features,
        the previous action (``prev``, rescaled to [-1, 1]), the observation memory's vector and the age
        of the teammates' data (``age [..., M]``, with ``ModelConfig.teammate_age``; None: all fresh), side by
        side.  ``forward`` takes this in place of the vector (as ``cnn_input`` for the grid): the PPO
        update builds it once per batch instead of in every pass.  The two forms cannot be confused: a
        raw vector is shorter unless the encoder adds nothing to it, and then they are the same numbers."""
        lead = vector.shape[:-1]
        v = vector.reshape(-1, vector.shape[-1])
        parts = [v]
        if self.relative is not None:
            parts.append(self.relative(v))
        if self.action_size:
            parts.append(prev.reshape(-1, self.action_size))
        if self.memory_vector:
            if memory_vector is None:
                raise ValueError("this network reads the observation memory (model.memory): pass its features")
            parts.append(memory_vector.reshape(-1, self.memory_vector))
        if self.age_size:
            parts.append(v.new_zeros(v.shape[0], self.age_size) if age is None else age.reshape(-1, self.age_size))
        return torch.cat(parts, -1).reshape(*lead, self.vector_in)

    def takes_as_is(self, vector: torch.Tensor) -> bool:
        """Whether ``vector`` is already the vector MLP's input (:meth:`vector_input`)."""
        return vector.shape[-1] == self.vector_in

    def forward(
        self,
        vector: torch.Tensor,
        grid: torch.Tensor,
        prev: torch.Tensor | None = None,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        age: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Encode a step (or ``[N, T]`` steps); ``prev`` is the previous action rescaled to [-1, 1], ``memory``
        the ``(vector, grid)`` features of :class:`fireevac.train.memory.ObservationMemory` (needed when
        ``ModelConfig.memory`` is on and the inputs are raw), ``age`` the teammates' data age (with
        ``ModelConfig.teammate_age``; None: fresh).  ``grid`` may be :meth:`cnn_input` and
        ``vector`` :meth:`vector_input` of the raw observation; then ``prev`` and ``memory`` are not read."""
        lead = vector.shape[:-1]
        if grid.is_floating_point() and grid.shape[-3] == self.cnn_channels:
            g = grid.reshape(-1, *grid.shape[-3:])  # already the CNN input (cnn_input)
        else:
            g = self.cnn_input(grid, memory[1] if memory is not None else None)
            g = g.reshape(-1, self.cnn_channels, *grid.shape[-2:])
        g = self.cnn(g)
        g = self.grid_fc(g)
        v = vector if self.takes_as_is(vector) else self.vector_input(vector, prev, memory[0] if memory else None, age)
        v = self.vec_fc(v.reshape(-1, self.vector_in))
        return torch.cat([g, v], -1).reshape(*lead, self.out_size)


def fit_age_input(state: dict[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """The weights ``state`` of a joint network without the teammate-age input, for ``model``, which has it
    (``ModelConfig.teammate_age``): the vector MLP's first layer gets zero weights for the age inputs (the
    last of its inputs), so that the network acts as the one it starts from until training moves them.  Any
    other ``state`` is returned as is."""
    enc = getattr(getattr(model, "trunk", None), "encoder", None)
    if not isinstance(enc, GridVectorEncoder) or not enc.age_size:
        return state
    out = dict(state)
    for key, w in state.items():  # the same layer under each module path that holds it (trunk, actor, ...)
        if key.endswith("encoder.vec_fc.0.weight") and w.shape[1] == enc.vector_in - enc.age_size:
            out[key] = torch.cat([w, w.new_zeros(w.shape[0], enc.age_size)], 1)
    return out


def fit_critic_input(state: dict[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """The weights ``state`` of a network without the privileged critic, for ``model``, which has it
    (``ModelConfig.privileged_critic``): every weight is ``state``'s but the critic head's, which keeps
    ``model``'s own initial weights (a new input: the old head has no place for it).  Any other ``state``
    is returned as is."""
    if not getattr(model, "reads_critic_state", False):
        return state
    own = model.state_dict()
    if all(k in state for k in own):
        return state

    def critic(key: str) -> bool:  # the head, under each module path that holds it
        return key.startswith(("critic_head.", "critic."))

    out = {k: v for k, v in state.items() if not critic(k)}
    out.update({k: v for k, v in own.items() if critic(k)})
    return out


class RecurrentCore(nn.Module):
    """An LSTM that restarts from zeros wherever ``is_init`` is set."""

    def __init__(self, input_size: int, hidden_size: int, num_layers: int = 1):
        super().__init__()
        self.lstm = nn.LSTM(input_size, hidden_size, num_layers=num_layers, batch_first=True)
        self.hidden_size, self.num_layers = hidden_size, num_layers

    def step(
        self, x: torch.Tensor, is_init: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step: ``x [B, F]``, ``is_init [B]``, state ``[B, layers, H]``."""
        keep = (~is_init).to(x.dtype).view(-1, 1, 1)
        h, c = h * keep, c * keep
        hs, cs = [], []
        for layer in range(self.num_layers):
            # one cell step with the LSTM's own weights: cheaper than nn.LSTM on a 1-step sequence (docs/training.md)
            weights = [getattr(self.lstm, f"{w}_l{layer}") for w in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
            x, c_l = torch.lstm_cell(x, (h[:, layer], c[:, layer]), *weights)
            hs.append(x)
            cs.append(c_l)
        return x, torch.stack(hs, 1), torch.stack(cs, 1)

    def sequence(self, x: torch.Tensor, is_init: torch.Tensor, h: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """Outputs for ``x [N, T, F]`` with resets ``is_init [N, T]`` and the state ``[N, layers, H]``
        before the first step of each row (zeroed where the row starts an episode).  The rows are cut at
        every reset into segments, padded at the end, and run through one ``nn.LSTM`` call, each segment
        from its own initial state (the row's stored state, or zeros)."""
        N, T, F = x.shape
        keep = (~is_init[:, 0]).to(x.dtype).view(-1, 1, 1)
        h0 = (h * keep).transpose(0, 1).contiguous()
        c0 = (c * keep).transpose(0, 1).contiguous()
        if T == 1 or not bool(is_init[:, 1:].any()):
            return self.lstm(x, (h0, c0))[0]
        starts = is_init.clone()
        starts[:, 0] = True
        flat = starts.reshape(-1)
        seg = flat.long().cumsum(0) - 1
        start_pos = flat.nonzero().squeeze(-1)
        S = start_pos.numel()
        offset = torch.arange(N * T, device=x.device) - start_pos[seg]
        lengths = torch.diff(start_pos, append=start_pos.new_tensor([N * T]))
        padded = x.new_zeros(S, int(lengths.max()), F)
        padded[seg, offset] = x.reshape(N * T, F)
        row_seg = seg.view(N, T)[:, 0]
        hs = x.new_zeros(self.num_layers, S, self.hidden_size).index_copy(1, row_seg, h0)
        cs = x.new_zeros(self.num_layers, S, self.hidden_size).index_copy(1, row_seg, c0)
        y = self.lstm(padded, (hs, cs))[0]
        return y[seg, offset].view(N, T, self.hidden_size)


class RecurrentTrunk(TensorDictModuleBase):
    """Encoder + LSTM as a TensorDict module writing ``"embed"`` (and, in step
    mode, the next recurrent state), for observations of ``layout`` on a map of ``grid_size`` cells."""

    def __init__(
        self,
        layout: ObservationLayout,
        grid_size: tuple[int, int],
        cfg: ModelConfig,
        action_low: torch.Tensor | None = None,
        action_high: torch.Tensor | None = None,
    ):
        super().__init__()
        D = 0 if action_low is None else int(torch.as_tensor(action_low).numel())
        self.encoder = GridVectorEncoder(layout, grid_size, cfg, D)
        if self.encoder.action_size:
            low = torch.as_tensor(action_low, dtype=torch.float32)
            high = torch.as_tensor(action_high, dtype=torch.float32)
            self.register_buffer("prev_mid", (high + low) / 2)
            self.register_buffer("prev_half", (high - low) / 2)
        self.core = RecurrentCore(self.encoder.out_size, cfg.lstm_hidden, cfg.lstm_layers)
        self.skip = cfg.skip_connection
        self.embed_size = cfg.lstm_hidden + (self.encoder.out_size if self.skip else 0)
        self.in_keys = [OBS_VECTOR, OBS_GRID, "is_init", STATE_H, STATE_C, PREV_ACTION]
        if self.encoder.memory_vector:
            self.in_keys += [MEMORY_VECTOR, MEMORY_GRID]
        if self.encoder.age_size:
            self.in_keys.append(OBS_AGE)
        self.out_keys = [EMBED, ("next", STATE_H), ("next", STATE_C)]

    def initial_state(self, batch: int, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Zero LSTM state for ``batch`` environments."""
        shape = (batch, self.core.num_layers, self.core.hidden_size)
        return torch.zeros(shape, device=device), torch.zeros(shape, device=device)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        vector, grid = tensordict.get(OBS_VECTOR), tensordict.get(OBS_GRID)
        is_init = tensordict.get("is_init").squeeze(-1)
        bd = tensordict.batch_dims
        lead = tensordict.batch_size
        h, c = tensordict.get(STATE_H, None), tensordict.get(STATE_C, None)
        if h is None or c is None:
            n = lead[0]
            h0, c0 = self.initial_state(n, vector.device)
            h = h0 if bd == 1 else h0.unsqueeze(1).expand(n, lead[1], *h0.shape[1:])
            c = c0 if bd == 1 else c0.unsqueeze(1).expand(n, lead[1], *c0.shape[1:])
        prev = tensordict.get(PREV_ACTION, None)
        memory = None
        if self.encoder.memory_vector:
            memory = (tensordict.get(MEMORY_VECTOR), tensordict.get(MEMORY_GRID))
        hint = tensordict.get(HINT) if getattr(self.encoder, "hint_size", 0) else None
        # the age only for an encoder that reads it (the team and generalist trunks inherit this forward)
        extra = {"age": tensordict.get(OBS_AGE, None)} if getattr(self.encoder, "age_size", 0) else {}
        if bd == 1:
            embed, h1, c1 = self.embed_step(vector, grid, is_init, h, c, prev, memory, hint, **extra)
            tensordict.set(EMBED, embed)
            tensordict.set(("next", STATE_H), h1)
            tensordict.set(("next", STATE_C), c1)
        elif bd == 2:
            embed = self.embed_sequence(vector, grid, is_init, h[:, 0], c[:, 0], prev, memory, hint, **extra)
            tensordict.set(EMBED, embed)
        else:
            raise ValueError(f"the trunk takes a [B] step or [N, T] sequences, got batch size {tuple(lead)}")
        return tensordict

    def embed_step(
        self,
        vector: torch.Tensor,
        grid: torch.Tensor,
        is_init: torch.Tensor,
        h: torch.Tensor,
        c: torch.Tensor,
        prev: torch.Tensor | None,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        hint: torch.Tensor | None = None,
        age: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step of B environments: ``(embed, h1, c1)`` from the observation, ``is_init [B]``, the
        state ``[B, layers, hidden]``, the previous action in physical units (None: zeros), the
        observation memory's features (with ``ModelConfig.memory``) and the teammates' data age
        ``[B, M]`` (with ``ModelConfig.teammate_age``; None: fresh); this network reads no ``hint``
        (``ModelConfig.scripted_hint`` is the generalist's)."""
        x = self.encoder(vector, grid, self._previous_action(prev, is_init, vector), memory, age)
        y, h1, c1 = self.core.step(x, is_init, h, c)
        return (torch.cat([y, x], -1) if self.skip else y), h1, c1

    def embed_sequence(
        self,
        vector: torch.Tensor,
        grid: torch.Tensor,
        is_init: torch.Tensor,
        h0: torch.Tensor,
        c0: torch.Tensor,
        prev: torch.Tensor | None,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        hint: torch.Tensor | None = None,
        age: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``embed [N, T, E]`` of N sequences of T steps (``is_init [N, T]``; ``h0, c0 [N, layers, hidden]``
        the state before each row's first step; ``vector`` and ``grid`` may be the encoder's inputs,
        ``ActorCritic.prepare_inputs``)."""
        prev = None if self.encoder.takes_as_is(vector) else self._previous_action(prev, is_init, vector)
        x = self.encoder(vector, grid, prev, memory, age)
        y = self.core.sequence(x, is_init, h0, c0)
        return torch.cat([y, x], -1) if self.skip else y

    def _previous_action(
        self, prev: torch.Tensor | None, is_init: torch.Tensor, vector: torch.Tensor
    ) -> torch.Tensor | None:
        """The previous action rescaled to [-1, 1], zero where ``is_init`` or where none is given."""
        if not self.encoder.action_size:
            return None
        shape = (*vector.shape[:-1], self.encoder.action_size)
        if prev is None:
            return vector.new_zeros(shape)
        keep = ~is_init.reshape(*vector.shape[:-1], 1)
        return ((prev.reshape(shape) - self.prev_mid) / self.prev_half) * keep


def pinned_mask(layout: Layout, pinned: tuple[str, ...] | list[str]) -> torch.Tensor:
    """Which of ``layout``'s joint action numbers ``ModelConfig.pinned_actions`` holds at the proposal (every
    rescuer of the named kind, the named component), as booleans."""
    wanted = set(pinned)
    return torch.tensor(
        [f"{kind}.{c}" in wanted for kind in layout.rescuers for c in ACTION_COMPONENTS[kind]], dtype=torch.bool
    )


class _HintParams(nn.Module):
    """``(embed, hint) -> (loc, scale)`` of the residual policy (``ModelConfig.scripted_hint``): the lean
    path's ``SquashedNormal.params`` over the actor head, for the TorchRL actor (whose ``TanhNormal`` then
    adds no shift of its own)."""

    def __init__(self, model: ActorCritic):
        super().__init__()
        self._model = [model]  # not a submodule: the head's weights are the model's own

    def forward(self, embed: torch.Tensor, hint: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        model = self._model[0]
        return model.dist.params(model.actor_head(embed), hint)


class ScaleCap(nn.Module):
    """``(loc, scale) -> (loc, min(scale, cap))`` after ``NormalParamExtractor`` (no parameters, so
    checkpoints without it load unchanged); ``cap`` None passes the scale through."""

    def __init__(self, cap: float | None):
        super().__init__()
        self.cap = cap

    def forward(self, params: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale = params
        return (loc, scale) if self.cap is None else (loc, scale.clamp_max(self.cap))


def initial_scale_bias(scale: float) -> float:
    """The pre-activation that ``biased_softplus_1.0`` (``softplus(x + softplus^-1(0.99)) + 0.01``) maps to
    ``scale``."""
    if not scale > 0.01:
        raise ValueError(f"init_scale must be > 0.01, got {scale}")
    return math.log(math.expm1(scale - 0.01)) - math.log(math.expm1(0.99))


def _head(n_in: int, hidden: int, n_out: int, gain: float) -> nn.Sequential:
    out = nn.Linear(hidden, n_out)
    nn.init.orthogonal_(out.weight, gain)
    nn.init.zeros_(out.bias)
    return nn.Sequential(nn.Linear(n_in, hidden), nn.Tanh(), out)


class ActorCritic(nn.Module):
    """The team's recurrent actor-critic for the team and observation of ``layout`` (the simulator's,
    ``Sim.layout``) on a map of ``grid_size`` (H, W) cells.

    ``actor`` (a ``ProbabilisticTensorDictSequential``: trunk, actor head,
    Tanh-Normal) writes ``"action"`` and ``"action_log_prob"``; ``critic``
    reads the trunk output ``"embed"`` the actor wrote and writes
    ``"state_value"``, so one PPO minibatch runs the trunk once for both
    losses.  ``value_net`` is trunk + critic head, for standalone use.
    """

    def __init__(self, layout: Layout, grid_size: tuple[int, int], cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        low, high = self._set_shapes(layout, grid_size)
        self.trunk = RecurrentTrunk(layout.obs, self.grid_size, cfg, low, high)
        self.actor_head = _head(self.trunk.embed_size, cfg.head_hidden, 2 * self.action_size, gain=0.01)
        with torch.no_grad():
            if cfg.init_scale != 1.0:
                self.actor_head[-1].bias[self.action_size :] = initial_scale_bias(cfg.init_scale)
            if cfg.centre_actions:
                # loc = upscale * tanh(raw / upscale) + mid = 0 before the tanh: the middle of the bounds
                mid = ((high + low) / 2).clamp(-0.99 * cfg.loc_bound, 0.99 * cfg.loc_bound)
                self.actor_head[-1].bias[: self.action_size] = cfg.loc_bound * torch.atanh(-mid / cfg.loc_bound)
        self.critic_head = _head(self.trunk.embed_size, cfg.head_hidden, 1, gain=1.0)
        self._wire(cfg)

    def _set_shapes(self, layout: Layout, grid_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Record the layout and the shapes it gives; register and return the action bounds."""
        self.layout, self.grid_size = layout, (int(grid_size[0]), int(grid_size[1]))
        low = torch.as_tensor(layout.action_low, dtype=torch.float32)
        high = torch.as_tensor(layout.action_high, dtype=torch.float32)
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        self.vector_size, self.action_size = layout.obs.vector_size, layout.action_size
        self.grid_shape = (layout.obs.grid_channels, *self.grid_size)
        return low, high

    def _wire(self, cfg: ModelConfig) -> None:
        """The TensorDict modules over ``trunk``, ``actor_head`` and ``critic_head``: ``actor`` (trunk,
        actor head, Tanh-Normal rescaled to the action bounds) and ``critic``; and the plain-tensor
        distribution ``dist`` of the lean path."""
        self.scale_cap = ScaleCap(cfg.scale_max)
        self.dist = SquashedNormal(
            self.action_low, self.action_high, cfg.loc_bound, cfg.scale_min, cfg.scale_max, cfg.hint_eps,
            pinned=pinned_mask(self.layout, cfg.pinned_actions) if cfg.pinned_actions else None,
        )  # fmt: skip
        hint = self.reads_hint
        if hint:  # the residual over the proposal: the lean path's numbers, then TanhNormal without its shift
            params = TensorDictModule(_HintParams(self), in_keys=[EMBED, HINT], out_keys=["loc", "scale"])
        else:
            params = TensorDictModule(
                nn.Sequential(self.actor_head, NormalParamExtractor(scale_lb=cfg.scale_min), self.scale_cap),
                in_keys=[EMBED],
                out_keys=["loc", "scale"],
            )
        dist = ProbabilisticTensorDictModule(
            in_keys=["loc", "scale"],
            out_keys=["action"],
            distribution_class=TanhNormal,
            distribution_kwargs={
                "low": self.action_low,
                "high": self.action_high,
                "tanh_loc": not hint,
                "upscale": cfg.loc_bound,
            },
            return_log_prob=True,
            log_prob_key="action_log_prob",
            default_interaction_type=InteractionType.RANDOM,
        )
        self.actor = ProbabilisticTensorDictSequential(self.trunk, params, dist)
        self.critic = TensorDictModule(self.critic_head, in_keys=[EMBED], out_keys=["state_value"])

    def set_scale_max(self, scale_max: float | None) -> None:
        """Cap the pre-tanh scale of every action at ``scale_max`` (None: no cap) in both forms of the
        distribution (the TorchRL actor and the lean path) and in ``cfg``, which checkpoints record."""
        if scale_max is not None and not scale_max > self.cfg.scale_min:
            raise ValueError(f"scale_max must be > scale_min ({self.cfg.scale_min}), got {scale_max}")
        # a new config, not an edit of the one given: that one may be the caller's (a TrainConfig's model)
        self.cfg = dataclasses.replace(self.cfg, scale_max=None if scale_max is None else float(scale_max))
        self.scale_cap.cap = self.dist.scale_max = self.cfg.scale_max

    @torch.no_grad()
    def act(
        self,
        vector: torch.Tensor,
        grid: torch.Tensor,
        is_init: torch.Tensor,
        h: torch.Tensor,
        c: torch.Tensor,
        prev: torch.Tensor | None,
        deterministic: bool = False,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        hint: torch.Tensor | None = None,
        age: torch.Tensor | None = None,
        critic_state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step of B environments without TensorDicts (the collector's fast path; the same numbers as
        ``actor`` then ``critic``): ``(action, log_prob, value [B, 1], h1, c1)``; ``hint`` is the scripted
        proposal of the step (``ModelConfig.scripted_hint``, :meth:`make_hint`), ``age`` the teammates'
        data age ``[B, M]``, read only with ``ModelConfig.teammate_age``, ``critic_state`` the privileged
        critic's input (``ModelConfig.privileged_critic``; without it that critic's value is NaN)."""
        extra = {"age": age} if self.uses_age else {}
        embed, h1, c1 = self.trunk.embed_step(vector, grid, is_init, h, c, prev, memory, hint, **extra)
        loc, scale = self.dist.params(self.actor_head(embed), hint)
        if deterministic:
            action = self.dist.deterministic(loc, hint)
            log_prob = self.dist.log_prob(action, loc, scale)
        else:
            action, log_prob = self.dist.sample(loc, scale, hint=hint)
        return action, log_prob, self.value(embed, critic_state), h1, c1

    def evaluate(
        self,
        vector: torch.Tensor,
        grid: torch.Tensor,
        is_init: torch.Tensor,
        h0: torch.Tensor,
        c0: torch.Tensor,
        prev: torch.Tensor | None,
        value_only: bool = False,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
        hint: torch.Tensor | None = None,
        age: torch.Tensor | None = None,
        critic_state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor]:
        """N sequences of T steps (see ``RecurrentTrunk.embed_sequence``): ``(loc, scale, value [N, T, 1])``
        of the pre-tanh Normal and the critic, one trunk pass for both (``(None, None, value)`` with
        ``value_only``); ``hint``, ``age`` and ``critic_state`` as in :meth:`act`."""
        extra = {"age": age} if self.uses_age else {}
        embed = self.trunk.embed_sequence(vector, grid, is_init, h0, c0, prev, memory, hint, **extra)
        value = self.value(embed, critic_state)
        if value_only:
            return None, None, value
        loc, scale = self.dist.params(self.actor_head(embed), hint)
        return loc, scale, value

    def value(self, embed: torch.Tensor, critic_state: torch.Tensor | None = None) -> torch.Tensor:
        """The critic's value ``[.., 1]`` of the trunk output ``embed``; the privileged critic
        (:attr:`reads_critic_state`) also reads ``critic_state`` and gives NaN without it."""
        if not self.reads_critic_state:
            return self.critic_head(embed)
        if critic_state is None:
            return embed.new_full((*embed.shape[:-1], 1), float("nan"))
        return self.critic_head(embed, critic_state)

    def initial_state(self, batch: int, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Zero LSTM state for ``batch`` environments."""
        return self.trunk.initial_state(batch, device)

    def prepare_inputs(self, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A batch (``[N, T]`` tensors under the names of ``fireevac.train.loss.SUB_BATCH_KEYS``) with
        ``grid`` and ``vector`` replaced by the encoder's inputs (``GridVectorEncoder.cnn_input`` and
        ``vector_input``), which :meth:`evaluate` takes in their place: the PPO update builds them once
        per batch, not in each of its passes.  The previous actions, the memory features and the teammates'
        data age (``age``) they hold are dropped.  A network whose encoder has no such form (the team
        network's) gets ``b`` as is."""
        enc = self.trunk.encoder
        if not isinstance(enc, GridVectorEncoder):
            return b
        out = {k: v for k, v in b.items() if k not in ("mem_vector", "mem_grid", "prev_action", "age")}
        out["grid"] = enc.cnn_input(b["grid"], b.get("mem_grid"))
        prev = self.trunk._previous_action(b.get("prev_action"), b["is_init"], b["vector"])
        out["vector"] = enc.vector_input(b["vector"], prev, b.get("mem_vector"), b.get("age"))
        return out

    @property
    def uses_age(self) -> bool:
        """Whether the network reads the age of the teammates' data (``ModelConfig.teammate_age``)."""
        return bool(getattr(self.trunk.encoder, "age_size", 0))

    @property
    def uses_memory(self) -> bool:
        """Whether the network reads the observation memory's features."""
        return bool(self.trunk.encoder.memory_vector)

    @property
    def reads_critic_state(self) -> bool:
        """Whether the critic reads the privileged summary of the true state (``ModelConfig.privileged_critic``)."""
        return bool(getattr(self.critic_head, "reads_critic_state", False))

    @property
    def reads_hint(self) -> bool:
        """Whether the network reads the scripted team's proposal (``ModelConfig.scripted_hint``)."""
        return bool(getattr(self.trunk.encoder, "hint_size", 0))

    def make_hint(self, sim):
        """A fresh :class:`fireevac.train.hint.ScriptedHint` for ``sim``'s environments (a ``Sim``: the
        scripted team reads its map, configuration and bounds, never its state), the source of this
        network's ``hint`` input; None without ``ModelConfig.scripted_hint``."""
        if not self.reads_hint:
            return None
        from fireevac.train.hint import ScriptedHint

        return ScriptedHint(sim)

    def make_memory(self) -> ObservationMemory | None:
        """A fresh :class:`fireevac.train.memory.ObservationMemory` for this network's input (None without
        ``ModelConfig.memory``)."""
        if not self.uses_memory:
            return None
        return ObservationMemory(self.layout.obs, self.grid_size, self.cfg.memory_horizon, self.cfg.memory_spread)

"""The recurrence of the PPO update (``RecurrentCore.sequence``): resets inside rows, against ``nn.LSTM``
run segment by segment and against the collection's step mode."""

from __future__ import annotations

import pytest
import torch

from fireevac.train.model import RecurrentCore


def reference(lstm: torch.nn.LSTM, x, reset, h0, c0):
    """``nn.LSTM`` run segment by segment: every reset starts a segment from zero states."""
    rows = []
    for n in range(x.shape[0]):
        starts = [t for t in range(x.shape[1]) if t == 0 or bool(reset[n, t])] + [x.shape[1]]
        outs = []
        for a, b in zip(starts[:-1], starts[1:], strict=True):
            if a == 0 and not bool(reset[n, 0]):
                state = (h0[:, n : n + 1], c0[:, n : n + 1])
            else:
                state = (torch.zeros_like(h0[:, n : n + 1]), torch.zeros_like(c0[:, n : n + 1]))
            outs.append(lstm(x[n : n + 1, a:b], state)[0])
        rows.append(torch.cat(outs, 1))
    return torch.cat(rows, 0)


def case(layers: int, N: int = 5, T: int = 9, F: int = 7, H: int = 6, seed: int = 0):
    """A core with random weights, inputs, resets of every kind and stored states ``[layers, N, H]``."""
    g = torch.Generator().manual_seed(seed)
    core = RecurrentCore(F, H, num_layers=layers)
    with torch.no_grad():
        for p in core.lstm.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.7)
    x = torch.randn(N, T, F, generator=g)
    reset = torch.zeros(N, T, dtype=torch.bool)
    reset[0, 0] = True  # a row that starts an episode: its stored state is ignored
    reset[1, 4] = True  # episodes that start inside rows
    reset[2, 1] = reset[2, 2] = reset[2, T - 1] = True
    reset[3, :] = True  # one-step episodes
    h0 = torch.randn(layers, N, H, generator=g)
    c0 = torch.randn(layers, N, H, generator=g)
    return core, x, reset, h0, c0


@pytest.mark.parametrize("layers", [1, 2])
def test_sequence_restarts_every_segment_as_nn_lstm_does(layers):
    """Outputs and every gradient equal ``nn.LSTM`` run segment by segment from zeros at each reset."""
    core, x, reset, h0, c0 = case(layers)
    w = torch.randn(x.shape[0], x.shape[1], core.hidden_size, generator=torch.Generator().manual_seed(1))
    outs, grads = [], []
    for run in (
        lambda x, h, c: core.sequence(x, reset, h.transpose(0, 1), c.transpose(0, 1)),
        lambda x, h, c: reference(core.lstm, x, reset, h, c),
    ):
        inputs = [t.clone().requires_grad_(True) for t in (x, h0, c0)]
        core.zero_grad(set_to_none=True)
        y = run(*inputs)
        (y * w).sum().backward()
        outs.append(y.detach())
        grads.append([t.grad for t in inputs] + [p.grad.clone() for p in core.lstm.parameters()])
    torch.testing.assert_close(outs[0], outs[1], atol=1e-5, rtol=1e-5)
    names = ["x", "h0", "c0"] + [n for n, _ in core.lstm.named_parameters()]
    for name, a, b in zip(names, grads[0], grads[1], strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=lambda m, name=name: f"{name}: {m}")
    # the stored state of a row that starts an episode gets no gradient, and changes nothing
    assert float(grads[0][1][:, 0].abs().max()) == 0.0


@pytest.mark.parametrize("layers", [1, 2])
def test_sequence_equals_its_steps(layers):
    """The update's sequence mode and the collection's step mode compute the same outputs."""
    core, x, reset, h0, c0 = case(layers)
    h, c = h0.transpose(0, 1), c0.transpose(0, 1)
    y = core.sequence(x, reset, h, c)
    steps = []
    for t in range(x.shape[1]):
        out, h, c = core.step(x[:, t], reset[:, t], h, c)
        steps.append(out)
    torch.testing.assert_close(y, torch.stack(steps, 1), atol=1e-5, rtol=1e-5)


def test_rows_without_inner_resets_continue_their_stored_state():
    """Without a reset past the first step a row is one ``nn.LSTM`` run from its stored state."""
    core, x, _, h0, c0 = case(1)
    reset = torch.zeros(x.shape[:2], dtype=torch.bool)
    y = core.sequence(x, reset, h0.transpose(0, 1), c0.transpose(0, 1))
    torch.testing.assert_close(y, core.lstm(x, (h0, c0))[0])

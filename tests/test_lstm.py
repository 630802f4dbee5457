"""The Numba LSTM recurrence of the PPO update (``fireevac.train.lstm``) against ``nn.LSTM``."""

from __future__ import annotations

import pytest
import torch

from fireevac.train.lstm import lstm_sequence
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
    g = torch.Generator().manual_seed(seed)
    lstm = torch.nn.LSTM(F, H, num_layers=layers, batch_first=True)
    with torch.no_grad():
        for p in lstm.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.7)
    x = torch.randn(N, T, F, generator=g)
    reset = torch.zeros(N, T, dtype=torch.bool)
    reset[0, 0] = True  # a row that starts an episode: its stored state is ignored
    reset[1, 4] = True  # episodes that start inside rows
    reset[2, 1] = reset[2, 2] = reset[2, T - 1] = True
    reset[3, :] = True  # one-step episodes
    h0 = torch.randn(layers, N, H, generator=g)
    c0 = torch.randn(layers, N, H, generator=g)
    return lstm, x, reset, h0, c0


@pytest.mark.parametrize("layers", [1, 2])
def test_outputs_and_gradients_equal_nn_lstm(layers):
    lstm, x, reset, h0, c0 = case(layers)
    leaves = [x, h0, c0]
    outs, grads = [], []
    w = torch.randn(x.shape[0], x.shape[1], lstm.hidden_size, generator=torch.Generator().manual_seed(1))
    for fn in (lstm_sequence, reference):
        inputs = [t.clone().requires_grad_(True) for t in leaves]
        lstm.zero_grad(set_to_none=True)
        y = fn(lstm, inputs[0], reset, inputs[1], inputs[2])
        (y * w).sum().backward()
        outs.append(y.detach())
        grads.append([t.grad for t in inputs] + [p.grad.clone() for p in lstm.parameters()])
    torch.testing.assert_close(outs[0], outs[1], atol=1e-5, rtol=1e-5)
    names = ["x", "h0", "c0"] + [n for n, _ in lstm.named_parameters()]
    for name, a, b in zip(names, grads[0], grads[1], strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=lambda m, name=name: f"{name}: {m}")
    # the stored state of a row that starts an episode gets no gradient, and changes nothing
    assert float(grads[0][1][:, 0].abs().max()) == 0.0


def test_core_sequence_equals_its_steps():
    """The update's sequence mode and the collection's step mode compute the same outputs."""
    torch.manual_seed(0)
    core = RecurrentCore(7, 6, num_layers=2)
    _, x, reset, h0, c0 = case(2)
    h, c = h0.transpose(0, 1), c0.transpose(0, 1)
    y = core.sequence(x, reset, h, c)
    steps = []
    for t in range(x.shape[1]):
        out, h, c = core.step(x[:, t], reset[:, t], h, c)
        steps.append(out)
    torch.testing.assert_close(y, torch.stack(steps, 1), atol=1e-5, rtol=1e-5)


def test_unsupported_inputs_raise():
    lstm, x, reset, h0, c0 = case(1)
    with pytest.raises(ValueError, match="float32 CPU"):
        lstm_sequence(lstm.double(), x.double(), reset, h0.double(), c0.double())
    with pytest.raises(ValueError, match="unidirectional"):
        lstm_sequence(torch.nn.LSTM(7, 6, batch_first=True, bidirectional=True), x, reset, h0, c0)
    with pytest.raises(ValueError, match="dropout"):
        lstm_sequence(torch.nn.LSTM(7, 6, num_layers=2, batch_first=True, dropout=0.5), x, reset, h0, c0)

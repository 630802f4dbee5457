"""The LSTM recurrence of the PPO update, forward and backward in Numba, with resets inside the rows.

``nn.LSTM`` on this machine's CPU build runs MKL-DNN's ``mkldnn_rnn_layer``: for the update's small
sequences (16 rows of 16 steps, 64 units) its forward and backward cost 2.0 and 2.8 ms per gradient
step, most of it per-step fixed cost, and an episode that starts inside a row forced
``RecurrentCore.sequence`` to split the rows into zero-padded segments first (a dozen more operations
each way).  :func:`lstm_sequence` computes the same function with the reset done in place (the state
is zeroed before every step whose ``reset`` flag is set) and the per-step products and gates in one
Numba kernel each way; the input products ``x W_ih^T + b_ih + b_hh`` and the recurrent weight's
gradient are one matrix product each over the whole sequence, left to PyTorch.

The arithmetic is PyTorch's LSTM (gate order i, f, g, o):
``i, f, o = sigmoid(.)``, ``g = tanh(.)``, ``c_t = f c_{t-1} + i g``, ``h_t = o tanh(c_t)``.
``tests/test_lstm.py`` checks outputs and every gradient against ``nn.LSTM`` run segment by segment.
It runs in float32 like ``nn.LSTM``; the sums are in a different order, so results agree to float
rounding (about 1e-6), not to the bit.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit

_FASTMATH = {"contract", "reassoc", "nsz"}
"""Numba's fast-math flags for the kernels: fused multiply-adds and reordered sums (the loops
vectorise), no assumption that values are finite."""

# tanh as Eigen's float rational approximation (x P(x^2) / Q(x^2) on [-7.905, 7.905], where float32's
# tanh is +-1): within 3e-7 of tanh everywhere, and a loop of it vectorises where libm's tanhf cannot
# (the scalar calls cost more than the products: 16 against 3 ns per value on this machine).
_A1, _A3, _A5, _A7 = np.float32(4.89352455891786e-03), np.float32(6.37261928875436e-04), np.float32(1.48572235717979e-05), np.float32(5.12229709037114e-08)  # fmt: skip  # noqa: E501
_A9, _A11, _A13 = np.float32(-8.60467152213735e-11), np.float32(2.00018790482477e-13), np.float32(-2.76076847742355e-16)  # fmt: skip  # noqa: E501
_B0, _B2, _B4, _B6 = np.float32(4.89352518554385e-03), np.float32(2.26843463243900e-03), np.float32(1.18534705686654e-04), np.float32(1.19825839466702e-06)  # fmt: skip  # noqa: E501
_TANH_CLAMP = np.float32(7.90531110763549805)
_HALF, _ONE, _ZERO = np.float32(0.5), np.float32(1.0), np.float32(0.0)


@njit(cache=True, inline="always", fastmath=_FASTMATH)
def _tanh(x):
    x = min(max(x, -_TANH_CLAMP), _TANH_CLAMP)
    x2 = x * x
    p = ((((((_A13 * x2 + _A11) * x2 + _A9) * x2 + _A7) * x2 + _A5) * x2 + _A3) * x2) + _A1
    q = ((_B6 * x2 + _B4) * x2 + _B2) * x2 + _B0
    return x * p / q


@njit(cache=True, fastmath=_FASTMATH)
def _forward(xg, reset, h0, c0, whh_t, gates, hs, cs, tcs):  # pragma: no cover - compiled
    """``xg [N, T, 4H]`` (input products with both biases), ``reset [N, T]``, ``h0, c0 [N, H]``,
    ``whh_t [H, 4H]`` (``W_hh`` transposed).  Writes the gate activations ``gates [N, T, 4H]``, the
    states ``hs, cs [N, T, H]`` and ``tcs = tanh(cs)``."""
    N, T, G = xg.shape
    H = G // 4
    # sigmoid(x) = 1/2 + tanh(x / 2) / 2 for the gates i, f, o; tanh for g: gate = off + mul tanh(mul' x)
    scale = np.full(G, _HALF, np.float32)
    offset = np.full(G, _HALF, np.float32)
    scale[2 * H : 3 * H] = _ONE
    offset[2 * H : 3 * H] = _ZERO
    pre = np.empty(G, np.float32)
    h = np.empty(H, np.float32)
    c = np.empty(H, np.float32)
    for n in range(N):
        h[:] = h0[n]
        c[:] = c0[n]
        for t in range(T):
            if reset[n, t]:
                h[:] = _ZERO
                c[:] = _ZERO
            for j in range(G):
                pre[j] = xg[n, t, j]
            for k in range(H):
                hk = h[k]
                if hk != _ZERO:
                    for j in range(G):
                        pre[j] += hk * whh_t[k, j]
            a = gates[n, t]
            for j in range(G):
                a[j] = offset[j] + scale[j] * _tanh(scale[j] * pre[j])
            for j in range(H):
                cn = a[H + j] * c[j] + a[j] * a[2 * H + j]
                tc = _tanh(cn)
                c[j] = cn
                h[j] = a[3 * H + j] * tc
                cs[n, t, j] = cn
                tcs[n, t, j] = tc
                hs[n, t, j] = h[j]


@njit(cache=True, fastmath=_FASTMATH)
def _backward(dy, reset, h0, c0, whh, gates, hs, cs, tcs, dxg, h_prev, dh0, dc0):  # pragma: no cover - compiled
    """Back-propagation through time of :func:`_forward` for the output gradient ``dy [N, T, H]``
    (``whh [4H, H]``, ``W_hh`` itself).  Writes ``dxg [N, T, 4H]`` (the gradient of the gate
    pre-activations, hence of ``xg``), ``h_prev [N, T, H]`` (the state each step read, for the weight
    gradient ``dxg^T h_prev``) and the gradients of the initial states ``dh0, dc0 [N, H]``."""
    N, T, G = dy.shape[0], dy.shape[1], gates.shape[2]
    H = G // 4
    dh = np.zeros(H, np.float32)
    dc = np.zeros(H, np.float32)
    c_prev = np.empty(H, np.float32)
    for n in range(N):
        dh[:] = _ZERO
        dc[:] = _ZERO
        for t in range(T - 1, -1, -1):
            start = reset[n, t]
            if start:
                c_prev[:] = _ZERO
                h_prev[n, t] = _ZERO
            elif t > 0:
                c_prev[:] = cs[n, t - 1]
                h_prev[n, t] = hs[n, t - 1]
            else:
                c_prev[:] = c0[n]
                h_prev[n, t] = h0[n]
            a = gates[n, t]
            d = dxg[n, t]
            for j in range(H):
                i = a[j]
                f = a[H + j]
                g = a[2 * H + j]
                o = a[3 * H + j]
                dhj = dy[n, t, j] + dh[j]
                tc = tcs[n, t, j]
                dcj = dc[j] + dhj * o * (_ONE - tc * tc)
                d[j] = dcj * g * i * (_ONE - i)
                d[H + j] = dcj * c_prev[j] * f * (_ONE - f)
                d[2 * H + j] = dcj * i * (_ONE - g * g)
                d[3 * H + j] = dhj * tc * o * (_ONE - o)
                dc[j] = dcj * f
            dh[:] = _ZERO
            if start:
                dc[:] = _ZERO
            else:
                for jj in range(G):
                    djj = d[jj]
                    for k in range(H):
                        dh[k] += djj * whh[jj, k]
        if reset[n, 0]:
            dh0[n] = _ZERO
            dc0[n] = _ZERO
        else:
            dh0[n] = dh
            dc0[n] = dc


def _numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().contiguous().numpy()


class _Recurrence(torch.autograd.Function):
    """``y [N, T, H]`` from the gate inputs ``xg [N, T, 4H]``, the resets, the initial states and ``W_hh``."""

    @staticmethod
    def forward(ctx, xg, reset, h0, c0, whh):
        N, T, G = xg.shape
        H = G // 4
        gates = torch.empty(N, T, G)
        hs = torch.empty(N, T, H)
        cs = torch.empty(N, T, H)
        tcs = torch.empty(N, T, H)
        r, h0n, c0n = _numpy(reset), _numpy(h0), _numpy(c0)
        _forward(_numpy(xg), r, h0n, c0n, _numpy(whh.t()), gates.numpy(), hs.numpy(), cs.numpy(), tcs.numpy())
        ctx.save_for_backward(reset, h0, c0, whh, gates, hs, cs, tcs)
        return hs

    @staticmethod
    def backward(ctx, dy):
        reset, h0, c0, whh, gates, hs, cs, tcs = ctx.saved_tensors
        N, T, G = gates.shape
        H = G // 4
        dxg = torch.empty(N, T, G)
        h_prev = torch.empty(N, T, H)
        dh0 = torch.empty(N, H)
        dc0 = torch.empty(N, H)
        _backward(
            _numpy(dy), _numpy(reset), _numpy(h0), _numpy(c0), _numpy(whh), gates.numpy(), hs.numpy(), cs.numpy(),
            tcs.numpy(), dxg.numpy(), h_prev.numpy(), dh0.numpy(), dc0.numpy(),
        )  # fmt: skip
        dwhh = dxg.reshape(-1, G).t() @ h_prev.reshape(-1, H) if ctx.needs_input_grad[4] else None
        return dxg, None, dh0, dc0, dwhh


def lstm_sequence(
    lstm: torch.nn.LSTM, x: torch.Tensor, reset: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor
) -> torch.Tensor:
    """The top layer's outputs ``[N, T, hidden]`` of ``lstm`` (batch-first, unidirectional, float32, on the
    CPU) over ``x [N, T, F]`` from the states ``h0, c0 [layers, N, hidden]``, every layer's state zeroed
    before each step where ``reset [N, T]`` is set (the first step's included)."""
    if lstm.bidirectional or not lstm.batch_first or lstm.proj_size or (lstm.dropout and lstm.training):
        raise ValueError("lstm_sequence takes a batch-first, unidirectional LSTM without projections or dropout")
    if x.device.type != "cpu" or x.dtype != torch.float32:
        raise ValueError(f"lstm_sequence runs on float32 CPU tensors, got {x.dtype} on {x.device}")
    reset = reset.to(torch.bool).contiguous()
    y = x
    for layer in range(lstm.num_layers):
        w_ih, w_hh = getattr(lstm, f"weight_ih_l{layer}"), getattr(lstm, f"weight_hh_l{layer}")
        bias = getattr(lstm, f"bias_ih_l{layer}") + getattr(lstm, f"bias_hh_l{layer}") if lstm.bias else None
        xg = torch.nn.functional.linear(y, w_ih, bias)
        y = _Recurrence.apply(xg.contiguous(), reset, h0[layer].contiguous(), c0[layer].contiguous(), w_hh)
    return y

"""A masked GRU sequence with a hand-written backward (TorchScript), for PPO's updates on CPU.

``masked_gru`` computes exactly what ``torch.nn.GRU`` computes over a (T, B, D) sequence whose
hidden state is multiplied by ``masks[t]`` before step t (a 0 restarts an episode's memory), with
the weights of an existing ``nn.GRU`` (so checkpoints are unchanged). The input projection is one
matmul over all steps; the recurrence and its backward are TorchScript loops with one small
matmul per step, and the weight gradient is one matmul over the whole sequence. At the PPO
minibatch shape (T 64, B 4, 304 -> 128) forward + backward takes about half the time of autograd
through ``nn.GRU`` (``benchmarks/nav_ppo_speed.py``), whose per-step backward graph is mostly
overhead at these sizes. ``tests/domains/navigation/test_gru.py`` checks values and gradients
against ``nn.GRU``.
"""

from __future__ import annotations

import warnings

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _recurrence_forward(
    gi: Tensor, h0: Tensor, masks: Tensor, w_hh: Tensor, b_hh: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Hidden states (T, B, H) plus what the backward needs: the masked previous states, the
    gates r, z, the candidate n and the hidden part of n's pre-activation."""
    T = gi.shape[0]
    H = h0.shape[1]
    wt = w_hh.t()
    h = h0
    hs: list[Tensor] = []
    hps: list[Tensor] = []
    rs: list[Tensor] = []
    zs: list[Tensor] = []
    ns: list[Tensor] = []
    ghn: list[Tensor] = []
    for t in range(T):
        hp = h * masks[t].unsqueeze(-1)
        gh = torch.addmm(b_hh, hp, wt)
        g = gi[t]
        rz = torch.sigmoid(g[:, : 2 * H] + gh[:, : 2 * H])
        r = rz[:, :H]
        z = rz[:, H:]
        gn = gh[:, 2 * H :]
        n = torch.tanh(torch.addcmul(g[:, 2 * H :], r, gn))
        h = n + z * (hp - n)
        hs.append(h)
        hps.append(hp)
        rs.append(r)
        zs.append(z)
        ns.append(n)
        ghn.append(gn)
    return (torch.stack(hs), torch.stack(hps), torch.stack(rs), torch.stack(zs),
            torch.stack(ns), torch.stack(ghn))


def _recurrence_backward(
    grad_hs: Tensor, masks: Tensor, w_hh: Tensor, hps: Tensor, rs: Tensor, zs: Tensor,
    ns: Tensor, ghn: Tensor,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Gradients w.r.t. the input projections (T, B, 3H), h0, w_hh and b_hh (BPTT)."""
    T = hps.shape[0]
    B = hps.shape[1]
    H = hps.shape[2]
    carry = torch.zeros_like(grad_hs[0])
    dgis: list[Tensor] = []
    dghs: list[Tensor] = []
    for i in range(T):
        t = T - 1 - i
        dh = grad_hs[t] + carry
        r = rs[t]
        z = zs[t]
        n = ns[t]
        dn_pre = dh * (1 - z) * (1 - n * n)
        dz_pre = dh * (hps[t] - n) * z * (1 - z)
        dr_pre = dn_pre * ghn[t] * r * (1 - r)
        dgh = torch.cat([dr_pre, dz_pre, dn_pre * r], 1)
        dgis.append(torch.cat([dr_pre, dz_pre, dn_pre], 1))
        dghs.append(dgh)
        carry = torch.addmm(dh * z, dgh, w_hh) * masks[t].unsqueeze(-1)
    dgis.reverse()
    dghs.reverse()
    flat = torch.stack(dghs).reshape(T * B, 3 * H)
    dw = flat.t().mm(hps.reshape(T * B, H))
    return torch.stack(dgis), carry, dw, flat.sum(0)


# TorchScript (deprecated in favour of torch.compile, which would unroll and compile every
# sequence length separately): the loops run without Python's per-op overhead.
with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    _recurrence_forward = torch.jit.script(_recurrence_forward)
    _recurrence_backward = torch.jit.script(_recurrence_backward)


class _MaskedRecurrence(torch.autograd.Function):
    @staticmethod
    def forward(ctx, gi: Tensor, h0: Tensor, masks: Tensor, w_hh: Tensor, b_hh: Tensor) -> Tensor:  # type: ignore[override]
        hs, hps, rs, zs, ns, ghn = _recurrence_forward(gi, h0, masks, w_hh, b_hh)
        ctx.save_for_backward(masks, w_hh, hps, rs, zs, ns, ghn)
        return hs

    @staticmethod
    def backward(ctx, grad_hs: Tensor) -> tuple[Tensor, Tensor, None, Tensor, Tensor]:  # type: ignore[override]
        masks, w_hh, hps, rs, zs, ns, ghn = ctx.saved_tensors
        dgi, dh0, dw, db = _recurrence_backward(grad_hs.contiguous(), masks, w_hh, hps, rs, zs,
                                                ns, ghn)
        return dgi, dh0, None, dw, db


def masked_gru(gru: nn.GRU, x: Tensor, h0: Tensor, masks: Tensor) -> Tensor:
    """Outputs (T, B, H) of the one-layer ``gru`` over ``x`` (T, B, D) from ``h0`` (B, H), the
    state multiplied by ``masks`` (T, B) before each step; the last output is the final state."""
    if gru.num_layers != 1 or gru.bidirectional or not gru.bias or gru.batch_first:
        raise ValueError("masked_gru needs a one-layer, unidirectional, biased, time-first nn.GRU")
    gi = F.linear(x, gru.weight_ih_l0, gru.bias_ih_l0)
    return _MaskedRecurrence.apply(gi, h0, masks.to(x.dtype), gru.weight_hh_l0, gru.bias_hh_l0)

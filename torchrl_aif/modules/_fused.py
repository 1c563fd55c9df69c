# ruff: noqa: UP006, UP045
"""The posterior filter's recurrence as one TorchScript loop (``VariationalRNN.filter``).

Kept in its own module, without postponed annotations, so that TorchScript reads the types.
The maths is that of :meth:`VariationalRNN.filter_step` without the prior: for each step
``t``, the state is reset where ``is_init``, the posterior MLP (``Linear - ReLU - Linear`` on
``cat(h, e_t)``, its embedding half ``pre = e W_e^T + b_1`` computed for all steps at once by
the caller) gives ``loc = tanh(.)``, ``scale = softplus(.) + min_scale``, ``z = loc + scale *
noise_t`` and ``h, c = LSTMCell(z, (h, c))``. Where TorchScript is unavailable (it is
deprecated in PyTorch), the same function runs as Python.
"""

import warnings

# TorchScript reads typing.List / Optional / Tuple, not the PEP 585 / 604 spellings
from typing import List, Optional, Tuple  # noqa: UP035

import torch
from torch import Tensor


def _posterior_recurrence(h: Tensor, c: Tensor, pre: Tensor, is_init: Optional[Tensor],
                         noise: Tensor, w1h: Tensor, w2: Tensor, b2: Tensor, w_ih: Tensor,
                         w_hh: Tensor, b_ih: Tensor, b_hh: Tensor, min_scale: float
                         ) -> Tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    prev: List[Tensor] = []
    hs: List[Tensor] = []
    cs: List[Tensor] = []
    zs: List[Tensor] = []
    locs: List[Tensor] = []
    scales: List[Tensor] = []
    for t in range(pre.shape[1]):
        if is_init is not None:
            keep = (~is_init[:, t]).unsqueeze(-1).to(h.dtype)
            h = h * keep
            c = c * keep
        prev.append(h)
        x = torch.relu(torch.nn.functional.linear(h, w1h) + pre[:, t])
        loc, raw = torch.nn.functional.linear(x, w2, b2).chunk(2, -1)
        loc = torch.tanh(loc)
        scale = torch.nn.functional.softplus(raw) + min_scale
        z = loc + scale * noise[:, t]
        h, c = torch.lstm_cell(z, (h, c), w_ih, w_hh, b_ih, b_hh)
        hs.append(h)
        cs.append(c)
        zs.append(z)
        locs.append(loc)
        scales.append(scale)
    return (torch.stack(hs, 1), torch.stack(cs, 1), torch.stack(zs, 1), torch.stack(locs, 1),
            torch.stack(scales, 1), torch.stack(prev, 1))


try:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        posterior_recurrence = torch.jit.script(_posterior_recurrence)
except Exception:  # noqa: BLE001 -- no TorchScript: the same loop in Python
    posterior_recurrence = _posterior_recurrence


# --- the same recurrence with a hand-written backward pass ---------------------------------
# Autograd records some 25 nodes per step and accumulates each weight's gradient step by step
# (a [4H, B] x [B, H] product per step for W_hh). The backward below runs the recurrence's
# adjoint as one TorchScript loop, keeps each step's gate and MLP gradients, and forms every
# weight gradient after the loop as one product over all B x T rows.

def _recurrence_forward(h: Tensor, c: Tensor, pre: Tensor, keep: Optional[Tensor],
                        noise: Tensor, w1h: Tensor, w2: Tensor, b2: Tensor, w_ih: Tensor,
                        w_hh: Tensor, b_ih: Tensor, b_hh: Tensor, min_scale: float
                        ) -> List[Tensor]:
    prev: List[Tensor] = []
    c_in: List[Tensor] = []
    hs: List[Tensor] = []
    cs: List[Tensor] = []
    zs: List[Tensor] = []
    locs: List[Tensor] = []
    scales: List[Tensor] = []
    xs: List[Tensor] = []
    dsoft: List[Tensor] = []
    acts: List[Tensor] = []
    tanh_c: List[Tensor] = []
    for t in range(pre.shape[1]):
        if keep is not None:
            k = keep[:, t].unsqueeze(-1)
            h = h * k
            c = c * k
        prev.append(h)
        c_in.append(c)
        x = torch.relu(torch.nn.functional.linear(h, w1h) + pre[:, t])
        loc, raw = torch.nn.functional.linear(x, w2, b2).chunk(2, -1)
        loc = torch.tanh(loc)
        scale = torch.nn.functional.softplus(raw) + min_scale
        z = loc + scale * noise[:, t]
        gates = (torch.nn.functional.linear(z, w_ih, b_ih)
                 + torch.nn.functional.linear(h, w_hh, b_hh))
        i, f, g, o = gates.chunk(4, -1)
        i = torch.sigmoid(i)
        f = torch.sigmoid(f)
        g = torch.tanh(g)
        o = torch.sigmoid(o)
        c = f * c + i * g
        tc = torch.tanh(c)
        h = o * tc
        hs.append(h)
        cs.append(c)
        zs.append(z)
        locs.append(loc)
        scales.append(scale)
        xs.append(x)
        dsoft.append(torch.sigmoid(raw))
        acts.append(torch.cat([i, f, g, o], -1))
        tanh_c.append(tc)
    return [torch.stack(v, 1) for v in (hs, cs, zs, locs, scales, prev, c_in, xs, dsoft, acts,
                                         tanh_c)]


def _recurrence_backward(dhs: Tensor, dcs: Tensor, dzs: Tensor, dlocs: Tensor,
                         dscales: Tensor, dprev: Tensor, keep: Optional[Tensor], noise: Tensor,
                         zs: Tensor, locs: Tensor, prev: Tensor, c_in: Tensor, xs: Tensor,
                         dsoft: Tensor, acts: Tensor, tanh_c: Tensor, w1h: Tensor, w2: Tensor,
                         w_ih: Tensor, w_hh: Tensor) -> List[Tensor]:
    B, T = dhs.shape[0], dhs.shape[1]
    H = w_hh.shape[1]
    dh = torch.zeros_like(dhs[:, 0])
    dc = torch.zeros_like(dcs[:, 0])
    d_gates: List[Tensor] = []
    d_outs: List[Tensor] = []
    d_pre: List[Tensor] = []
    for s in range(T):
        t = T - 1 - s
        dh = dh + dhs[:, t]
        dc = dc + dcs[:, t]
        act = acts[:, t]
        i = act[:, :H]
        f = act[:, H:2 * H]
        g = act[:, 2 * H:3 * H]
        o = act[:, 3 * H:]
        tc = tanh_c[:, t]
        dc = dc + dh * o * (1 - tc * tc)
        dg_all = torch.cat([dc * g * i * (1 - i), dc * c_in[:, t] * f * (1 - f),
                            dc * i * (1 - g * g), dh * tc * o * (1 - o)], -1)
        dc = dc * f
        dz = dzs[:, t] + torch.mm(dg_all, w_ih)
        dh = torch.mm(dg_all, w_hh) + dprev[:, t]
        loc = locs[:, t]
        d_out = torch.cat([(dlocs[:, t] + dz) * (1 - loc * loc),
                           (dscales[:, t] + dz * noise[:, t]) * dsoft[:, t]], -1)
        da = torch.mm(d_out, w2) * (xs[:, t] > 0).to(dh.dtype)
        dh = dh + torch.mm(da, w1h)
        if keep is not None:
            k = keep[:, t].unsqueeze(-1)
            dh = dh * k
            dc = dc * k
        d_gates.append(dg_all)
        d_outs.append(d_out)
        d_pre.append(da)
    d_gates.reverse()
    d_outs.reverse()
    d_pre.reverse()
    dG = torch.stack(d_gates, 1).reshape(B * T, -1)
    dO = torch.stack(d_outs, 1).reshape(B * T, -1)
    dA = torch.stack(d_pre, 1)
    rows_prev = prev.reshape(B * T, -1)
    db = dG.sum(0)
    return [dh, dc, dA, torch.mm(dA.reshape(B * T, -1).t(), rows_prev),
            torch.mm(dO.t(), xs.reshape(B * T, -1)), dO.sum(0),
            torch.mm(dG.t(), zs.reshape(B * T, -1)), torch.mm(dG.t(), rows_prev), db, db]


try:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        _recurrence_forward_s = torch.jit.script(_recurrence_forward)
        _recurrence_backward_s = torch.jit.script(_recurrence_backward)
except Exception:  # noqa: BLE001 -- no TorchScript: the same loops in Python
    _recurrence_forward_s, _recurrence_backward_s = _recurrence_forward, _recurrence_backward


class _PosteriorRecurrence(torch.autograd.Function):
    @staticmethod
    def forward(ctx, h, c, pre, keep, noise, w1h, w2, b2, w_ih, w_hh, b_ih, b_hh, min_scale):
        (hs, cs, zs, locs, scales, prev, c_in, xs, dsoft, acts,
         tanh_c) = _recurrence_forward_s(h, c, pre, keep, noise, w1h, w2, b2, w_ih, w_hh, b_ih,
                                         b_hh, min_scale)
        ctx.save_for_backward(keep, noise, zs, locs, prev, c_in, xs, dsoft, acts, tanh_c, w1h,
                              w2, w_ih, w_hh)
        ctx.has_keep = keep is not None
        return hs, cs, zs, locs, scales, prev

    @staticmethod
    def backward(ctx, dhs, dcs, dzs, dlocs, dscales, dprev):
        keep, *saved = ctx.saved_tensors
        grads = _recurrence_backward_s(dhs, dcs, dzs, dlocs, dscales, dprev,
                                       keep if ctx.has_keep else None, *saved)
        dh, dc, dpre, dw1h, dw2, db2, dw_ih, dw_hh, db_ih, db_hh = grads
        return (dh, dc, dpre, None, None, dw1h, dw2, db2, dw_ih, dw_hh, db_ih, db_hh, None)


def posterior_recurrence_manual(h: Tensor, c: Tensor, pre: Tensor, is_init: Optional[Tensor],
                                noise: Tensor, w1h: Tensor, w2: Tensor, b2: Tensor,
                                w_ih: Tensor, w_hh: Tensor, b_ih: Tensor, b_hh: Tensor,
                                min_scale: float):
    """:func:`posterior_recurrence` with the hand-written backward pass (same arguments,
    same outputs); the noise gets no gradient."""
    keep = None if is_init is None else (~is_init).to(h.dtype)
    return _PosteriorRecurrence.apply(h, c, pre, keep, noise, w1h, w2, b2, w_ih, w_hh, b_ih,
                                      b_hh, min_scale)

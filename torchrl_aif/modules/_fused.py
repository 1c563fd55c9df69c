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

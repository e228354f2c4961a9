"""Shared by the NeuRO tests: autograd against central differences on a module's parameters."""

from collections.abc import Callable

import pytest
import torch


@pytest.fixture
def fd_check_largest() -> Callable[..., int]:
    """``(module, objective, grads)``: for the ``tensors`` parameter tensors of ``module`` with
    the largest derivatives in ``grads`` (name -> gradient) and their ``entries`` largest
    entries each, the central difference of ``objective()`` (step ``h``) equals the gradient
    (rel 1e-3, abs 1e-6). Returns how many compared derivatives were non-trivial (> 1e-6)."""

    def check(module: torch.nn.Module, objective: Callable[[], torch.Tensor],
              grads: dict[str, torch.Tensor], tensors: int = 3, entries: int = 2,
              h: float = 1e-5) -> int:
        params = dict(module.named_parameters())
        top = sorted((n for n, g in grads.items() if g is not None),
                     key=lambda n: -float(grads[n].abs().max()))[:tensors]
        checked = 0
        for name in top:
            flat_p, g = params[name].view(-1), grads[name].reshape(-1)
            for j in torch.argsort(g.abs(), descending=True)[:entries].tolist():
                with torch.no_grad():
                    old = float(flat_p[j])
                    flat_p[j] = old + h
                    up = float(objective())
                    flat_p[j] = old - h
                    down = float(objective())
                    flat_p[j] = old
                fd = (up - down) / (2 * h)
                assert fd == pytest.approx(float(g[j]), rel=1e-3, abs=1e-6), (name, j)
                checked += abs(fd) > 1e-6
        return checked

    return check

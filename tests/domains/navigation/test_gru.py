"""The masked GRU of the PPO update equals ``nn.GRU`` with state resets, in values and
gradients."""

import pytest
import torch

from tbro_domains.navigation.agents.gru import masked_gru


def reference(gru: torch.nn.GRU, x, h0, masks):
    """Step by step through nn.GRU, the state multiplied by the mask before each step."""
    h, outs = h0.unsqueeze(0), []
    for t in range(x.shape[0]):
        h = h * masks[t].view(1, -1, 1)
        out, h = gru(x[t : t + 1], h)
        outs.append(out)
    return torch.cat(outs)


@pytest.mark.parametrize("seed", [0, 1])
def test_values_and_gradients_equal_nn_gru_with_resets(seed: int) -> None:
    torch.manual_seed(seed)
    gru = torch.nn.GRU(7, 5).double()
    x = torch.randn(9, 4, 7, dtype=torch.float64, requires_grad=True)
    h0 = torch.randn(4, 5, dtype=torch.float64, requires_grad=True)
    masks = (torch.rand(9, 4) > 0.25).double()
    masks[0, 1] = 0.0
    got, want = masked_gru(gru, x, h0, masks), reference(gru, x, h0, masks)
    assert torch.allclose(got, want, atol=1e-12)
    w = torch.randn_like(got)
    params = [x, h0, *gru.parameters()]
    g_got = torch.autograd.grad((got * w).sum(), params)
    g_want = torch.autograd.grad((want * w).sum(), params)
    for a, b, name in zip(g_got, g_want, ["x", "h0", "w_ih", "w_hh", "b_ih", "b_hh"], strict=True):
        assert torch.allclose(a, b, atol=1e-12), name
    # a reset really cuts the memory: the gradient of a post-reset output w.r.t. h0 is zero
    (g_h0,) = torch.autograd.grad(masked_gru(gru, x, h0, torch.zeros(9, 4).double())[-1].sum(),
                                  [h0])
    assert float(g_h0.abs().max()) == 0.0


def test_gradcheck_and_float32() -> None:
    torch.manual_seed(2)
    gru = torch.nn.GRU(3, 2).double()
    x = torch.randn(4, 2, 3, dtype=torch.float64, requires_grad=True)
    h0 = torch.randn(2, 2, dtype=torch.float64, requires_grad=True)
    masks = torch.tensor([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda a, b: masked_gru(gru, a, b, masks), (x, h0))
    g32 = torch.nn.GRU(3, 2)
    g32.load_state_dict({k: v.float() for k, v in gru.state_dict().items()})
    got = masked_gru(g32, x.float().detach(), h0.float().detach(), masks.float())
    assert torch.allclose(got, reference(g32, x.float(), h0.float(), masks.float()), atol=1e-6)
    with pytest.raises(ValueError, match="one-layer"):
        masked_gru(torch.nn.GRU(3, 2, num_layers=2), x.float(), h0.float(), masks.float())

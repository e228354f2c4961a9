"""The irregular-step LSTM backbone."""

import pytest
import torch

from tbro_domains.power_grid.data import FEATURES
from tbro_domains.power_grid.model import IrregularLSTM

torch.set_num_threads(1)


def test_output_shape_and_dt_sensitivity():
    torch.manual_seed(0)
    dt = FEATURES.index("dt")
    net = IrregularLSTM(len(FEATURES), hidden=8, dt_column=dt)
    x = torch.randn(3, 10, len(FEATURES))
    f = net(x)
    assert f.shape == (3, net.feat_dim)
    x2 = x.clone()
    x2[:, 3, dt] += 5.0  # a long gap in the middle of the history changes the features
    assert (net(x2) - f).abs().max() > 1e-4
    # the learned decay is a second path for the gap: it matters even with a frozen LSTM input
    no_decay = IrregularLSTM(len(FEATURES), hidden=8, dt_column=None)
    no_decay.load_state_dict(net.state_dict())
    assert (no_decay(x) - f).abs().max() > 1e-4


def test_rejects_wrong_shapes():
    net = IrregularLSTM(len(FEATURES), hidden=4)
    with pytest.raises(ValueError, match="x must have shape"):
        net(torch.zeros(2, len(FEATURES)))
    with pytest.raises(ValueError, match="n_features"):
        IrregularLSTM(0)
    with pytest.raises(ValueError, match="hidden"):
        IrregularLSTM(3, hidden=0)

"""The generic forward-hook recorder: shapes, order, handles always removed, modes restored."""
import pytest
import torch
from torch import nn

from stages.hooks import capture_activations


def actor() -> nn.Module:
    """A pursuit-actor-shaped MLP: 18 -> 400 -> 300 -> 2 (ReLU, ReLU, tanh)."""
    return nn.Sequential(nn.Linear(18, 400), nn.ReLU(), nn.Linear(400, 300), nn.ReLU(), nn.Linear(300, 2), nn.Tanh())


def n_hooks(model: nn.Module) -> int:
    return sum(len(m._forward_hooks) for m in model.modules())


def test_captures_layers_in_order_and_concatenates_batches():
    model = actor()
    with capture_activations(model, ["1", "3", "5"]) as acts:
        out1 = model(torch.randn(4, 18))
        out2 = model(torch.randn(3, 18))
        assert not torch.is_grad_enabled()
    assert acts["1"].shape == (7, 400) and acts["3"].shape == (7, 300)
    both = acts.concat()
    assert both.shape == (7, 702)
    assert torch.equal(both[:4, 700:], out1) and torch.equal(both[4:, 700:], out2)
    assert (both[:, :700] >= 0).all()
    assert acts.concat(["5", "1"]).shape == (7, 402)
    assert n_hooks(model) == 0


def test_handles_removed_and_mode_restored_on_error():
    model = actor().train()
    with pytest.raises(RuntimeError):
        with capture_activations(model, ["1"]):
            assert not model.training
            raise RuntimeError("boom")
    assert n_hooks(model) == 0
    assert model.training


def test_unknown_layer_names_the_choices_and_sets_no_hook():
    model = actor()
    with pytest.raises(KeyError, match="no submodule 'fc9'.*submodules: 0, 1"):
        with capture_activations(model, ["1", "fc9"]):
            pass
    assert n_hooks(model) == 0


def test_clear_bounds_memory_and_eval_mode_off_keeps_grad():
    model = actor()
    with capture_activations(model, ["3"], eval_mode=False) as acts:
        model(torch.randn(2, 18)).sum().backward()
        assert len(acts) == 1
        acts.clear()
        assert len(acts) == 0
        with pytest.raises(ValueError, match="not run"):
            acts["3"]
    assert model[0].weight.grad is not None

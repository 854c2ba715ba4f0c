"""Forward-hook activation capture over named submodules of any ``torch.nn.Module``.

Domain-agnostic: the obstacle CNN's 4096 penultimate units and the pursuit actor's 702 (400 + 300
post-ReLU + 2 post-tanh) are captured the same way::

    with capture_activations(model, ["net.1", "net.3", "net.5"]) as acts:
        for batch in batches:
            out = model(batch)
    behaviour = acts.concat()          # (total rows, 400 + 300 + 2), layers in the order given

Inside the block the model is in eval mode and autograd is off (``eval_mode=True``, the default);
on exit the hooks are always removed and the model's training flag is restored, even when the
block raises.
"""
from __future__ import annotations

import contextlib
from typing import Iterator, Sequence

import torch
from torch import nn


class Activations:
    """The outputs of the hooked layers, one list of batches per layer, in hook order."""

    def __init__(self, layers: Sequence[str]) -> None:
        self.layers = tuple(layers)
        self._batches: dict[str, list[torch.Tensor]] = {name: [] for name in self.layers}

    def _hook(self, name: str):
        def hook(_module: nn.Module, _inputs, output) -> None:
            if not isinstance(output, torch.Tensor):
                raise TypeError(f"layer {name!r} returned {type(output).__name__}, not a tensor")
            # clone: a later in-place op in the model must not change what was recorded
            self._batches[name].append(output.detach().to("cpu", copy=True))
        return hook

    def __getitem__(self, name: str) -> torch.Tensor:
        """All batches of layer ``name`` concatenated on dim 0."""
        if name not in self._batches:
            raise KeyError(f"layer {name!r} was not hooked; hooked: {', '.join(self.layers)}")
        batches = self._batches[name]
        if not batches:
            raise ValueError(f"layer {name!r} has not run a forward pass yet")
        return torch.cat(batches, dim=0)

    def __len__(self) -> int:
        """Number of forward passes recorded (batches of the first layer)."""
        return len(self._batches[self.layers[0]]) if self.layers else 0

    def as_dict(self) -> dict[str, torch.Tensor]:
        """Layer name -> (rows, ...) tensor."""
        return {name: self[name] for name in self.layers}

    def concat(self, layers: Sequence[str] | None = None) -> torch.Tensor:
        """(rows, features): the given layers (default: all, in hook order) flattened and joined."""
        names = self.layers if layers is None else tuple(layers)
        parts = [self[name].flatten(start_dim=1) for name in names]
        rows = {p.shape[0] for p in parts}
        if len(rows) > 1:
            raise ValueError(f"layers recorded different row counts {sorted(rows)}: {names}")
        return torch.cat(parts, dim=1)

    def clear(self) -> None:
        """Drop what was recorded (the hooks stay); call between batches to bound memory."""
        for batches in self._batches.values():
            batches.clear()


def named_module(model: nn.Module, name: str) -> nn.Module:
    """The submodule called ``name`` (``model.named_modules()``), or a KeyError listing the names."""
    modules = dict(model.named_modules())
    if name not in modules:
        known = ", ".join(n for n in modules if n)
        raise KeyError(f"{type(model).__name__} has no submodule {name!r}; submodules: {known}")
    return modules[name]


@contextlib.contextmanager
def capture_activations(model: nn.Module, layers: Sequence[str], eval_mode: bool = True
                        ) -> Iterator[Activations]:
    """Record the forward outputs of ``layers`` (names from ``named_modules``) while the block runs.

    With ``eval_mode`` the model is put in eval mode and ``torch.no_grad`` is active in the block;
    the previous training flag is restored on exit. Hooks are removed in every case.
    """
    if not layers:
        raise ValueError("capture_activations needs at least one layer name")
    if len(set(layers)) != len(layers):
        raise ValueError(f"layer names repeat: {list(layers)}")
    targets = [named_module(model, name) for name in layers]   # fail before any hook is set
    acts = Activations(layers)
    handles = []
    was_training = model.training
    try:
        for name, module in zip(layers, targets):
            handles.append(module.register_forward_hook(acts._hook(name)))
        if eval_mode:
            model.eval()
            with torch.no_grad():
                yield acts
        else:
            yield acts
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)

"""Mixed precision, defined once: the ``amp`` choices every command and function takes, their check, and the
autocast context they run under (training, evaluation, the planner's prediction, the closed loop, benchmarks).

    from pip_native.amp import autocast, check_amp
    amp = check_amp(amp)                 # "off" or "bf16", else a ValueError naming the choices
    with autocast(device, amp):          # bfloat16 autocast on the device's type; a no-op for "off"
        pred = model(batch)
"""

from __future__ import annotations

import contextlib

import torch

__all__ = ["AMP_CHOICES", "check_amp", "autocast"]

#: "off": float32 as stored; "bf16": bfloat16 autocast (fast on CPUs with AMX / AVX-512-BF16 and on recent GPUs)
AMP_CHOICES = ("off", "bf16")


def check_amp(amp, name: str = "amp") -> str:
    """``amp`` if it is one of :data:`AMP_CHOICES`, else a ValueError naming ``name`` and the choices."""
    if not isinstance(amp, str) or amp not in AMP_CHOICES:
        raise ValueError(f"`{name}` must be {' or '.join(repr(c) for c in AMP_CHOICES)}; got {amp!r}")
    return amp


def autocast(device, amp: str):
    """The context ``amp`` runs under on ``device`` (a torch.device or its name): bfloat16 autocast for "bf16",
    nothing for "off"."""
    if check_amp(amp) == "off":
        return contextlib.nullcontext()
    kind = device.type if isinstance(device, torch.device) else torch.device(device).type
    return torch.autocast(kind, dtype=torch.bfloat16)

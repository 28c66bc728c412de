"""Training tests share a 2-core machine: one torch thread."""

from __future__ import annotations

try:
    import torch
except ImportError:  # the tests that need torch skip themselves
    torch = None

if torch is not None:
    torch.set_num_threads(1)

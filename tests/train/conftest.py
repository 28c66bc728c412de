"""Training tests share a 2-core machine: one torch thread. SB3's default logger
creates a folder per ``learn`` call; the tests' models put it under pytest's tmp_path."""

from __future__ import annotations

import pytest

try:
    import torch
except ImportError:  # the tests that need torch skip themselves
    torch = None

if torch is not None:
    torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _sb3_log_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))

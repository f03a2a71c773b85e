"""Shared test set-up: one torch thread (2-core machines run several test processes), repo root as cwd."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="session")
def _single_thread_and_root():
    import torch

    torch.set_num_threads(1)
    old = os.getcwd()
    os.chdir(ROOT)  # the plug-ins file configs/plugins.yaml is resolved relative to the working directory
    yield
    os.chdir(old)

"""Test-session settings. Under pytest-xdist (the README's test command runs one worker per
core) each worker keeps to one torch thread, as do the processes it starts, so that workers
do not stall each other on a small machine."""

from __future__ import annotations

import os

import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"
    torch.set_num_threads(1)

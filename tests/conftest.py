"""Shared test set-up: under ``pytest -n N`` (pytest-xdist) each worker gets its share of the
cores for torch's intra-op threads, so N workers do not each start one thread per core."""

import os

import torch

_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
if _workers > 1:
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _workers))

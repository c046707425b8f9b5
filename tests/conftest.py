"""Suite-wide set-up. ``make test`` runs the suite on one pytest-xdist worker per core, and each
worker computes with one torch thread: two workers of two threads each on two cores made the
suite's trainings up to four times slower than alone (torch's threads spin while they wait for a
core), so the suite gained a quarter instead of nearly half."""
import os

import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["OMP_NUM_THREADS"] = "1"  # for the commands the tests start, too
    torch.set_num_threads(1)

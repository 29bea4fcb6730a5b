import os

import torch as th

# Tiny networks run fastest single-threaded, and pytest-xdist already uses every core.
th.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")

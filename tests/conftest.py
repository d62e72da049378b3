"""Suite-wide settings."""

import os

# The suite runs numba's parallel kernels at the machine's thread count. Without a chosen count, a test
# process that imports torch would settle at one thread once an env is made (the client policy of
# auv_env.threads.share_with_torch), and the parallel kernels would go untested; that policy is tested
# in fresh processes (tests/test_threads.py), which drop this setting, as do the client examples
# (tests/test_clients.py), which run at the package's defaults.
cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
os.environ.setdefault("OMP_NUM_THREADS", str(cores))

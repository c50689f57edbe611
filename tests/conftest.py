import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# a persistent compilation cache makes repeated test runs much faster; the sub-second compilations
# too (min time 0): the tests and their command lines dispatch hundreds of small operations eagerly
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "lstp_jax_jit"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

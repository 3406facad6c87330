import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")

# One persistent XLA compilation cache for the whole test session, fresh each session:
# the CLI tests start ~30 `bnjax` processes that compile the same few programs, and a
# cache hit replaces a compile (a small run's process: 26 s -> 11 s on this 2-core CPU).
# It changes no number (the same executable is loaded instead of rebuilt). Set before
# JAX is imported; subprocesses inherit it through the environment.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="bnjax_test_xla_cache_")
    atexit.register(shutil.rmtree, _cache, True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    # The xdist workers and their subprocesses share the cache. Without a size limit JAX
    # writes an entry unlocked (jax/_src/lru_cache.py), so a process could read another's
    # half-written entry ("truncated stream", seen once in CI: JAX then compiles, no
    # number changes). A limit turns on JAX's file lock around every read and write;
    # 16 GiB is never reached, so nothing is evicted. Needs `filelock` (dev extra).
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(16 << 30))

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", max_examples=25, deadline=None)
settings.load_profile("ci")

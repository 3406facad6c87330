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
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    # Only compiles of 0.5 s or more are cached. With a size limit every write lists the
    # whole directory and reads each entry's access time under the lock below (its
    # eviction check), so the cost of a write grows with the cache. Caching every compile
    # (minimum 0) also stored each eager op's program: 2474 entries by the end of the suite,
    # 837-838 s for the suite and 2m43 of system time. At 0.5 s: 221 entries, 644-665 s,
    # 1m00 (two runs each, 2-core EPYC; 0.2 s: 328 entries, 696 s; 1.0 s: 185 entries,
    # 800 s, the subprocesses compile more again).
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
    # The xdist workers and their subprocesses share the cache. Without a size limit JAX
    # writes an entry unlocked (jax/_src/lru_cache.py), so a process could read another's
    # half-written entry ("truncated stream", seen once in CI: JAX then compiles, no
    # number changes). A limit turns on JAX's file lock around every read and write;
    # 16 GiB is never reached, so nothing is evicted. Needs `filelock` (dev extra).
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(16 << 30))

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", max_examples=25, deadline=None)
settings.load_profile("ci")

"""How every compiled kernel of the project is compiled: one decorator, so they are all compiled alike.

`kernel` is numba's `njit` with its on-disk cache, and:
- without numba's reference counting (its runtime, NRT). A kernel takes
  arrays its caller owns and writes into them; it allocates nothing (the hot
  loops must not), so there is nothing for the count to free. Counted, every
  array a call passes or a record holds costs an atomic increment on the way
  in and a decrement on the way out, and the batch flight
  (tools.flights.batch_flight) spent most of its time there
  (tools/bench/bench_batch.py measures it). A kernel that does allocate fails
  to compile ("NRT required but not enabled"), so a hot loop cannot start
  allocating unnoticed: allocate in Python (the batch flight's LoopScratch)
  or with plain `njit` outside the loop. numba uses the same switch
  (`_nrt=False`) for its own allocation-free kernels (numba.cpython.unicode).
- inlined into its callers by LLVM (`forceinline`): a call passes each record
  field by field (an array is seven of them), and the inlined body lets LLVM
  share what two kernels compute of the same values. The callers are
  themselves kernels, so a loop such as the batch flight is one function.
`inline="always"` is numba's own inlining (of its typed IR, before LLVM);
cycle_step uses it so its callers see through its tuples of law records.

The cache lives in a folder named by a digest of the project's sources
(`sources_digest`), under NUMBA_CACHE_DIR when it is set, else under the
checkout's `.numba_cache/`. numba checks a cached kernel against its own
file's time stamp only, and a caller carries its callees compiled into it:
after an edit of a callee's file it loaded the caller's stale code (seen
here: a changed rigid body flew the old one). A new digest is a new folder,
so an edit anywhere compiles everything once, and nothing stale is loaded.
Importing this module sets numba's cache folder; every kernel module
imports it for the decorator before it defines a kernel.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numba
from numba import njit

PACKAGES = ("bridge", "outer_loop", "sitl", "tools")
ROOT = Path(__file__).resolve().parents[1]

_OPTIONS = {"cache": True, "_nrt": False, "forceinline": True}


def sources_digest(suffixes: tuple[str, ...] = (".py",), packages: tuple[str, ...] = PACKAGES) -> str:
    """sha256 over the packages' files with these suffixes, their paths and contents, in a fixed order."""
    h = hashlib.sha256()
    for package in packages:
        for path in sorted((ROOT / package).rglob("*")):
            if path.suffix in suffixes and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _cache_dir() -> str:
    name = "qball-sitl-" + sources_digest()[:16]
    for base in (os.environ.get("NUMBA_CACHE_DIR") or str(ROOT / ".numba_cache"),
                 os.path.join(tempfile.gettempdir(), "qball-sitl-numba")):   # a read-only install
        folder = os.path.join(base, name)
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            return folder
    raise OSError(f"no writable folder for numba's cache (NUMBA_CACHE_DIR, {ROOT / '.numba_cache'}, the temp folder)")


numba.config.CACHE_DIR = _cache_dir()


def kernel(fn=None, *, inline: str = "never"):
    """@kernel or @kernel(inline="always"): an allocation-free compiled function (see the module)."""
    decorate = njit(inline=inline, **_OPTIONS)
    return decorate if fn is None else decorate(fn)

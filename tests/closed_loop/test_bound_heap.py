"""bound_heap: large blocks keep their own mappings after glibc would have moved them to the heap."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

PROBE = r"""
import ctypes, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
if sys.argv[2] == "bound":
    from navfuse.closed_loop import bound_heap
    assert bound_heap()

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
a = np.ones(6 << 20, np.uint8)   # 6 MiB: mapped (above the default 128 KiB threshold) ...
del a                            # ... and freed: glibc now raises its threshold to 6 MiB
b = np.ones(5 << 20, np.uint8)   # 5 MiB: from the heap by default, mapped when bounded
print(libc.mallinfo2().hblkhd >> 20)
"""


def _mapped_mib(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, str(ROOT), mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_bound_heap_keeps_a_5_mib_block_mapped_after_a_6_mib_one_was_freed():
    try:
        default = _mapped_mib("default")
    except subprocess.CalledProcessError as err:  # a libc without mallinfo2 (not glibc ≥ 2.33)
        pytest.skip(f"no mallinfo2: {err.stderr[-200:]}")
    assert default < 5  # glibc's dynamic threshold: the 5 MiB block came from the heap
    assert _mapped_mib("bound") >= 5  # its own mapping, returned to the system when freed


FAULTS = r"""
import ctypes, resource, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
if sys.argv[2] == "bound":
    from navfuse.closed_loop import bound_heap
    assert bound_heap()
elif sys.argv[2] == "mmap_only":  # the mmap threshold alone, glibc's trim threshold left at its default
    from navfuse.closed_loop import MMAP_THRESHOLD_BYTES
    assert ctypes.CDLL("libc.so.6").mallopt(-3, MMAP_THRESHOLD_BYTES)
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):  # a frame's worth of sub-threshold blocks, made and dropped 20 times
    a = [np.ones(600_000, np.uint8) for _ in range(8)]
    del a
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", FAULTS, str(ROOT), mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_bound_heap_keeps_the_freed_heap_top_for_the_next_frame():
    """Eight 600 kB blocks (4.8 MB, 1 172 pages) made and dropped 20 times. With the mmap threshold
    fixed and glibc's trim threshold left at its 128 KiB, the free heap top goes back to the system
    every round and is faulted in again (≈ 22 800 faults measured); bound_heap keeps it, and only
    the first round faults (≈ 1 200)."""
    trimmed, kept = _faults("mmap_only"), _faults("bound")
    assert trimmed > 10 * 1172  # faulted in again round after round
    assert kept < 3 * 1172 and kept * 5 < trimmed  # about the first round's pages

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

"""Fix sources: anything that turns a flight into absolute horizontal fixes.

:class:`FixSource` is the protocol the study runner uses; :mod:`.parametric` draws
fixes from the truth (studies, GNSS-like fixes before denial); a CVGL adapter over
``mgs2net.localize`` implements the same protocol.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from navfuse.records import Fix, GeoOrigin


@runtime_checkable
class FixSource(Protocol):
    """Produces the fixes valid in ``[t_start, t_end)`` for a flight.

    ``truth`` is the flight's TRUTH_DTYPE array (a CVGL source renders the camera at those
    poses; a parametric one perturbs the positions). Returns fixes sorted by ``t_arrival``.
    """

    def fixes(self, truth: np.ndarray, origin: GeoOrigin, t_start: float, t_end: float) -> list[Fix]: ...


from navfuse.fixsources.parametric import ParametricFixConfig, ParametricFixSource  # noqa: E402

__all__ = ["FixSource", "ParametricFixConfig", "ParametricFixSource"]

"""The world the UAV flies over: tile sources (orthophoto + DSM), gallery, training pairs.

Every source answers :meth:`TileSource.read` for a north-up :class:`GroundWindow` of the
local NED frame. See :mod:`sim.world.base` for the interface.
"""

from sim.world.base import VARIANTS, Material, OrthoRaster, TileSource, TileSourceError, WindowOutsideSourceError
from sim.world.georef import GroundWindow

__all__ = ["VARIANTS", "GroundWindow", "Material", "OrthoRaster", "TileSource", "TileSourceError", "WindowOutsideSourceError"]

"""
The node's map worker: each accepted ``/map`` converted to a raster off the tick's path.

A large OccupancyGrid takes seconds to convert; the tick must not wait for it. The message is
checked on arrival (frame, origin, sizes, cell count), converted in a thread of its own, and the
core's raster replaced once the conversion is done; a map refused at either step leaves the
previous one in place and is reported in diagnostics. Anything else a conversion raises is a
failure of the map thread (``on_failure``): counted, logged with its traceback, and the previous
map kept too.
"""
from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable

from msg_adapters.occupancy_grid import check_occupancy_grid, occupancy_grid_to_raster
from nav_msgs.msg import OccupancyGrid

from ..common.errors import RecogError
from ..data.raster import MapRaster


def raster_of_grid(msg: OccupancyGrid, *checks) -> MapRaster:
    """Convert a /map off the tick's path, lit pixels listed too (the crops start from them)."""
    raster = occupancy_grid_to_raster(msg, *checks)
    raster.lit_pixels()
    return raster


class MapWorker:
    """Converts accepted maps in its own thread and hands each raster to ``core.use_map``."""

    def __init__(self, core, settings, frame: str, logger, status: str = "none",
                 on_failure: Callable[[BaseException], object] = lambda error: None):
        """Take the node's ``Settings``: they give the map's limits when each map comes."""
        self.core = core
        self.settings = settings
        self.on_failure = on_failure
        self.frame = frame
        self.logger = logger
        self.status = status           # what diagnostics report as ``map``
        self.last_error: str | None = None
        self.rejected = 0
        self.future: Future | None = None
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="recog_map")

    def submit(self, msg: OccupancyGrid) -> None:
        """Check a /map now and convert it in the worker; refuse it with the reason."""
        s = self.settings
        try:
            check_occupancy_grid(msg, self.frame, s.max_map_cells, s.max_abs_position_m)
        except RecogError as error:
            self._rejected(error)
            return
        except Exception as error:
            self.last_error = f"check failed: {error!r}"
            self.on_failure(error)
            return
        previous = self.status
        self.status = f"converting {msg.info.width} x {msg.info.height} cells"
        self.future = self._pool.submit(raster_of_grid, msg, self.frame, s.max_map_cells,
                                        s.max_abs_position_m)
        self.future.add_done_callback(lambda f: self._done(f, msg, previous))

    def _done(self, future: Future, msg: OccupancyGrid, previous: str) -> None:
        if future.cancelled():
            return
        try:
            self.core.use_map(future.result())
        except RecogError as error:
            self.status = previous
            self._rejected(error)
            return
        except Exception as error:  # a fault of the conversion, not of the map: say so
            self.status = previous
            self.last_error = f"conversion failed: {error!r}"
            self.on_failure(error)
            return
        self.status = (f"/map {msg.info.width} x {msg.info.height} cells at "
                       f"{msg.info.resolution:.2f} m")
        self.last_error = None
        self.logger.info(f"map received: {self.status}")

    def _rejected(self, error: Exception) -> None:
        self.rejected += 1
        self.last_error = str(error)
        self.logger.error(f"/map rejected, keeping the previous map: {error}")

    def close(self) -> None:
        """Stop the worker; a conversion in progress is abandoned."""
        self._pool.shutdown(wait=False, cancel_futures=True)

"""A short stereo VO room for the back ends' tests (built once per process)."""
from functools import lru_cache

from fejgraph.blas_threads import limit_blas_threads

#: the window (poses) the room is built for
WINDOW = 6


@lru_cache(maxsize=None)
def small_stereo_room():
    """4 s of the stereo VO room (map seed 3, noise seed 4) for a window of :data:`WINDOW` poses."""
    from sims.vo_room import VoRoomConfig, build_vo_room

    limit_blas_threads(1)
    return build_vo_room(VoRoomConfig(camera="stereo", duration_s=4.0, window=WINDOW), 3, 4)

"""Which cameras of a rig are live: counts, arrival rates, loss and recovery (no ROS).

The carver node's bookkeeping, beside :class:`~voxpose_core.sync.StampSynchronizer`: the node
tells :class:`CameraHealth` of every image it receives (or refuses) and of every batch of frames
the synchronizer closes; it gets back the cameras that were lost or came back, to log.

- A camera is **lost** when it is missing from ``stale_frames`` closed frames in a row: a
  camera that stops is missing from every frame the synchronizer closes after its timeout
  (counted in stamp order on closed frames, not on arrival times: behind a long carve the
  cameras' backlogs drain at different paces). When every camera stops no frame closes; their
  rates fall to 0 after ``silent_ns``.
- A lost camera is **back** as soon as it is in a closed frame again; nothing restarts, the
  synchronizer carves k of n meanwhile when ``min_cameras`` allows.
- Per camera: images received, bad (refused by the caller's checks), the arrival rate over the
  last ``rate_window`` images (0 once silent for ``silent_ns``), and the synchronizer's own
  counts (missing, late, repeated, backwards) merged into :meth:`stats`.

Times are integer nanoseconds of one monotonic clock chosen by the caller.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Dict, Hashable, Iterable, List, Optional


@dataclass(frozen=True)
class HealthEvent:
    """A change of a camera's state: ``kind`` is ``"lost"`` or ``"back"``.

    ``missing_run`` is the number of closed frames in a row that lacked the camera when it was
    lost (0 for ``back``).
    """

    camera: Hashable
    kind: str
    missing_run: int = 0


class CameraHealth:
    """Liveness and counts of the cameras of one rig.

    Parameters
    ----------
    cameras : iterable of hashable
        Camera names, in rig order.
    stale_frames : int
        A camera missing from this many closed frames in a row is lost.
    silent_ns : int
        A camera silent for this long has rate 0.
    rate_window : int
        Arrivals kept per camera for its rate.

    Attributes
    ----------
    received_, bad_ : dict
        Camera -> images received (accepted) / refused.
    lost_ : set
        Cameras lost now.
    losses_, recoveries_ : dict
        Camera -> how many times it was lost / came back.
    """

    def __init__(self, cameras: Iterable[Hashable], stale_frames: int = 5,
                 silent_ns: int = 2 * 10**9, rate_window: int = 64):
        self.cameras = tuple(cameras)
        if not self.cameras:
            raise ValueError("CameraHealth needs at least one camera")
        if int(stale_frames) < 1:
            raise ValueError(f"stale_frames must be >= 1, got {stale_frames}")
        if int(silent_ns) <= 0:
            raise ValueError(f"silent_ns must be > 0, got {silent_ns}")
        self.stale_frames = int(stale_frames)
        self.silent_ns = int(silent_ns)
        self.received_ = {c: 0 for c in self.cameras}
        self.bad_ = {c: 0 for c in self.cameras}
        self.losses_ = {c: 0 for c in self.cameras}
        self.recoveries_ = {c: 0 for c in self.cameras}
        self.lost_: set = set()
        self._arrivals = {c: deque(maxlen=max(2, int(rate_window))) for c in self.cameras}
        self._run = {c: 0 for c in self.cameras}  # closed frames in a row without it
        self._missing_seen = {c: 0 for c in self.cameras}

    def _check(self, camera) -> None:
        if camera not in self.received_:
            raise KeyError(f"unknown camera {camera!r} (expected one of {list(self.cameras)})")

    # ------------------------------------------------------------------ inputs
    def on_image(self, camera: Hashable, now_ns: int) -> None:
        """One accepted image of ``camera`` arrived at ``now_ns``."""
        self._check(camera)
        self.received_[camera] += 1
        self._arrivals[camera].append(int(now_ns))

    def on_bad(self, camera: Hashable) -> None:
        """One image of ``camera`` was refused."""
        self._check(camera)
        self.bad_[camera] += 1

    def on_frames(self, frames, missing_counts: Dict[Hashable, int]) -> List[HealthEvent]:
        """Frames just closed by the synchronizer, and its ``missing_`` counts after them.

        ``missing_counts`` counts the dropped frames too (which are never given out), so the
        run of frames without a camera includes them.

        Returns
        -------
        list of HealthEvent
            Cameras back in the frames, then cameras lost, in rig order.
        """
        back, lost = [], []
        for c in self.cameras:
            gone = int(missing_counts[c]) - self._missing_seen[c]
            self._missing_seen[c] = int(missing_counts[c])
            with_c = [i for i, fr in enumerate(frames) if c in fr.items]
            if with_c:
                # frames close oldest first and a frame closes the older ones before it, so
                # the run is what came after its newest frame with this camera
                self._run[c] = sum(1 for fr in frames[with_c[-1] + 1:] if c not in fr.items)
                if c in self.lost_:
                    self.lost_.discard(c)
                    self.recoveries_[c] += 1
                    back.append(HealthEvent(c, "back"))
            else:
                self._run[c] += gone
            if c not in self.lost_ and self._run[c] >= self.stale_frames:
                lost.append(self._lose(c, self._run[c]))
        return back + lost

    def _lose(self, c, run: int) -> HealthEvent:
        self.lost_.add(c)
        self.losses_[c] += 1
        return HealthEvent(c, "lost", run)

    # ------------------------------------------------------------------ outputs
    def rate_hz(self, camera: Hashable, now_ns: int) -> float:
        """Arrivals per second over the last ``rate_window`` images; 0 when silent."""
        self._check(camera)
        arr = self._arrivals[camera]
        if len(arr) < 2 or int(now_ns) - arr[-1] >= self.silent_ns:
            return 0.0
        span = (arr[-1] - arr[0]) / 1e9
        return (len(arr) - 1) / span if span > 0 else 0.0

    def stats(self, now_ns: int, sync_stats: Optional[dict] = None) -> dict:
        """Camera -> ``rate_hz``, ``received``, ``bad``, ``lost`` (bool), ``losses``, and the
        synchronizer's ``missing``, ``late``, ``repeated``, ``backwards`` when given its
        :meth:`~voxpose_core.sync.StampSynchronizer.stats`."""
        out = {}
        for c in self.cameras:
            d = {"rate_hz": round(self.rate_hz(c, now_ns), 2), "received": self.received_[c],
                 "bad": self.bad_[c], "lost": c in self.lost_, "losses": self.losses_[c]}
            if sync_stats is not None:
                for k in ("missing", "late", "repeated", "backwards"):
                    d[k] = sync_stats[k][c]
            out[c] = d
        return out

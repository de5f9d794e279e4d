"""Which cameras of a rig are live: counts, arrival rates, loss and recovery (no ROS).

The carver node's bookkeeping, beside :class:`~voxpose_core.sync.StampSynchronizer`: the node
tells :class:`CameraHealth` of every image it receives (or refuses) and of every batch of frames
the synchronizer closes (made with ``report_dropped=True``, so that the dropped frames are in
the batches too); it gets back the cameras that were lost or came back, to log.

The frames are followed one by one in stamp order (the order the synchronizer closes them in),
so the events do not depend on how the frames were batched: one frame at a time or a backlog
of frames closed by one message (behind a long carve) give the same events in the same order.

- A camera is **lost** at the ``stale_frames``-th closed frame in a row without it (complete,
  partial or dropped): a camera that stops is missing from every frame the synchronizer closes
  after its timeout (counted in stamp order on closed frames, not on arrival times: behind a
  long carve the cameras' backlogs drain at different paces). When every camera stops no frame
  closes; their rates fall to 0 after ``silent_ns``.
- A lost camera is **back** at the next closed frame that has it; nothing restarts, the
  synchronizer carves k of n meanwhile when ``min_cameras`` allows. An outage that starts and
  ends within one batch gives its ``lost`` and then its ``back``.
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
    lost (``stale_frames``; 0 for ``back``); ``stamp_ns`` is the stamp of the frame that made
    the change (the ``stale_frames``-th frame without it, or the first one with it again).
    """

    camera: Hashable
    kind: str
    missing_run: int = 0
    stamp_ns: Optional[int] = None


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

    def on_frames(self, frames, missing_counts: Optional[Dict[Hashable, int]] = None
                  ) -> List[HealthEvent]:
        """Frames just closed by the synchronizer, dropped ones included, in stamp order.

        Parameters
        ----------
        frames : sequence of SyncedFrame
            Every frame the synchronizer closed since the last call, as it gave them out (a
            :class:`~voxpose_core.sync.StampSynchronizer` made with ``report_dropped=True``);
            only their ``missing`` cameras are read.
        missing_counts : dict, optional
            The synchronizer's ``missing_`` counts after these frames: when given, checked
            against the frames (a frame closed but not handed over would make the runs wrong).

        Returns
        -------
        list of HealthEvent
            In the order of the frames that made them (within one frame, in rig order).

        Raises
        ------
        ValueError
            When ``missing_counts`` counts frames without a camera that are not in ``frames``
            (the synchronizer does not report its dropped frames, or a batch was skipped).
        """
        frames = list(frames)
        if missing_counts is not None:
            for c in self.cameras:
                counted = int(missing_counts[c]) - self._missing_seen[c]
                seen = sum(1 for fr in frames if c in fr.missing)
                if counted != seen:
                    raise ValueError(
                        f"camera {c!r}: the synchronizer counts {counted} closed frames without "
                        f"it since the last call, the frames given have {seen}: give every "
                        f"frame closed (a StampSynchronizer with report_dropped=True)")
            self._missing_seen = {c: int(missing_counts[c]) for c in self.cameras}
        events = []
        for fr in frames:
            for c in self.cameras:
                if c in fr.missing:
                    self._run[c] += 1
                    if c not in self.lost_ and self._run[c] >= self.stale_frames:
                        self.lost_.add(c)
                        self.losses_[c] += 1
                        events.append(HealthEvent(c, "lost", self._run[c], fr.stamp_ns))
                else:
                    self._run[c] = 0
                    if c in self.lost_:
                        self.lost_.discard(c)
                        self.recoveries_[c] += 1
                        events.append(HealthEvent(c, "back", 0, fr.stamp_ns))
        return events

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

"""Pairing of per-camera messages into synchronized frames by header stamp (no ROS).

The live counterpart of ``BagReader.frames``: a node feeds every camera message to
:class:`StampSynchronizer` and gets back the frames that are now complete. message_filters'
ApproximateTime has no wheel, and its policy (one slow camera holds back every frame) is not the
one we want; this one is:

- a message joins the open frame whose reference stamp (the first stamp seen for it) is within
  ``slop_ns`` of its own, else it opens a new frame;
- a frame is given out as soon as every camera is in it; frames are given out in strictly
  increasing stamp order, and a complete frame never waits for an older incomplete one (the
  older one is closed first: emitted with what it has when ``min_cameras`` allows, else
  dropped);
- an incomplete frame is closed as soon as it cannot complete any more (each missing camera has
  already sent a later stamp: a camera's messages arrive in order), or ``timeout_ns`` after its
  first message, or when more than ``max_pending`` frames are open (the oldest goes);
- a message for a frame already closed (late), a second message of one camera for one frame
  (repeated) and a stamp older than that camera's newest (backwards) are counted, per camera;
- with ``report_dropped=True`` the dropped frames are given out too, in their place in stamp
  order among the others, flagged ``dropped`` and without items (their stamp and the cameras
  they had): a consumer that follows the cameras frame by frame (e.g.
  :class:`~voxpose_core.camera_health.CameraHealth`) then sees every closed frame, whatever
  batches they come in.

Memory is bounded: at most ``max_pending`` open frames of at most ``len(cameras)`` items.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Hashable, Iterable, List, Optional, Tuple


@dataclass
class SyncedFrame:
    """One synchronized frame.

    Attributes
    ----------
    stamp_ns : int
        The frame's reference stamp (the stamp of its first message).
    items : dict
        Camera -> the item given to :meth:`StampSynchronizer.add` (empty for a dropped frame).
    missing : tuple
        Cameras absent from the frame (empty for a complete frame), in ``cameras`` order.
    dropped : bool
        A frame closed with fewer than ``min_cameras`` cameras, given out only by a
        synchronizer made with ``report_dropped=True``: not to be used, only to be counted.
    present : tuple
        Cameras the frame had, in ``cameras`` order (for a dropped frame too); by default the
        keys of ``items``.
    """

    stamp_ns: int
    items: Dict[Hashable, object]
    missing: Tuple[Hashable, ...] = ()
    dropped: bool = False
    present: Optional[Tuple[Hashable, ...]] = None

    def __post_init__(self):
        if self.present is None:
            self.present = tuple(self.items)

    @property
    def complete(self) -> bool:
        return not self.missing


@dataclass
class _Open:
    stamp_ns: int
    opened_ns: int  # the now_ns of its first message
    items: Dict[Hashable, object] = field(default_factory=dict)


class StampSynchronizer:
    """Groups per-camera messages by header stamp.

    Parameters
    ----------
    cameras : iterable of hashable
        The cameras of a frame (names), in the order used for ``missing``.
    slop_ns : int
        Largest stamp difference (ns) within one frame; 0 for exactly equal stamps.
    timeout_ns : int
        An incomplete frame is closed this long (in ``now_ns`` units) after its first message.
    min_cameras : int, optional
        Smallest number of cameras an incomplete frame may be emitted with (k of n). Default:
        all of them, i.e. incomplete frames are dropped.
    max_pending : int
        Largest number of open frames; the oldest is closed when a message opens one more.
    report_dropped : bool
        Give out the dropped frames too (``dropped=True``, no items), in stamp order among the
        others; default False: only the frames to use are given out.

    Attributes
    ----------
    emitted_ : int
        Frames given out to be used (complete or partial; not the dropped ones).
    partial_ : int
        Of those, frames given out with fewer than all cameras.
    dropped_ : int
        Frames closed with fewer than ``min_cameras`` cameras (never given out).
    missing_ : dict
        Camera -> number of closed frames (dropped or partial) that lacked it.
    late_ : dict
        Camera -> messages for a frame already closed (or older than the last closed frame).
    repeated_ : dict
        Camera -> second messages of one camera for one open frame (the first one is kept).
    backwards_ : dict
        Camera -> messages whose stamp is older than that camera's newest stamp.
    joined_ : int or None
        The reference stamp of the frame the last message went into (opened or joined; it may
        have been closed by that same call), or None when it was late or repeated: a consumer
        that works on a frame's items as they arrive (carving camera by camera) keys its
        partial work by this, the ``stamp_ns`` the frame comes out with.
    """

    def __init__(self, cameras: Iterable[Hashable], slop_ns: int = 0, timeout_ns: int = 10**9,
                 min_cameras: Optional[int] = None, max_pending: int = 32,
                 report_dropped: bool = False):
        self.cameras = tuple(cameras)
        if not self.cameras:
            raise ValueError("StampSynchronizer needs at least one camera")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"duplicate camera names in {list(self.cameras)}")
        n = len(self.cameras)
        self.min_cameras = n if min_cameras is None else int(min_cameras)
        if not 1 <= self.min_cameras <= n:
            raise ValueError(f"min_cameras must be in [1, {n}], got {min_cameras}")
        self.slop_ns = int(slop_ns)
        if self.slop_ns < 0:
            raise ValueError(f"slop_ns must be >= 0, got {slop_ns}")
        self.timeout_ns = int(timeout_ns)
        if self.timeout_ns <= 0:
            raise ValueError(f"timeout_ns must be > 0, got {timeout_ns}")
        self.max_pending = int(max_pending)
        if self.max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.report_dropped = bool(report_dropped)
        self._known = set(self.cameras)
        self._open: List[_Open] = []  # sorted by stamp_ns
        self._last: Dict[Hashable, Optional[int]] = {c: None for c in self.cameras}
        self._closed_up_to: Optional[int] = None  # reference stamp of the newest closed frame
        self.emitted_ = self.partial_ = self.dropped_ = 0
        self.missing_ = {c: 0 for c in self.cameras}
        self.late_ = {c: 0 for c in self.cameras}
        self.repeated_ = {c: 0 for c in self.cameras}
        self.backwards_ = {c: 0 for c in self.cameras}
        self.joined_: Optional[int] = None

    # ------------------------------------------------------------------ public
    @property
    def pending(self) -> int:
        """Number of open frames."""
        return len(self._open)

    def add(self, camera: Hashable, stamp_ns: int, item, now_ns: int) -> List[SyncedFrame]:
        """Add one camera's message; returns the frames closed by it (oldest first; the dropped
        ones among them only with ``report_dropped``).

        Raises
        ------
        KeyError
            For a camera not given to the constructor.
        """
        if camera not in self._known:
            raise KeyError(f"unknown camera {camera!r} (expected one of {list(self.cameras)})")
        stamp_ns, now_ns = int(stamp_ns), int(now_ns)
        out: List[SyncedFrame] = []
        last = self._last[camera]
        if last is not None and stamp_ns < last:
            self.backwards_[camera] += 1
        else:
            self._last[camera] = stamp_ns
        fr = self._match(stamp_ns)
        self.joined_ = None
        if fr is not None:
            if camera in fr.items:
                self.repeated_[camera] += 1
            else:
                fr.items[camera] = item
                self.joined_ = fr.stamp_ns
        elif self._closed_up_to is not None and stamp_ns <= self._closed_up_to + self.slop_ns:
            self.late_[camera] += 1  # its frame (or a newer one) was given out already
        else:
            self._insert(_Open(stamp_ns, now_ns, {camera: item}))
            self.joined_ = stamp_ns
            while len(self._open) > self.max_pending:
                out.append(self._close_oldest())
        out.extend(self._settle(now_ns))
        return [f for f in out if f is not None]

    def poll(self, now_ns: int) -> List[SyncedFrame]:
        """Close the frames that timed out by ``now_ns`` (call it from a timer)."""
        return [f for f in self._settle(int(now_ns)) if f is not None]

    def flush(self) -> List[SyncedFrame]:
        """Close every open frame (end of stream)."""
        out = []
        while self._open:
            out.append(self._close_oldest())
        return [f for f in out if f is not None]

    def stats(self) -> dict:
        """The counters as one plain dict (for logs and diagnostics)."""
        return {"emitted": self.emitted_, "partial": self.partial_, "dropped": self.dropped_,
                "pending": self.pending, "missing": dict(self.missing_),
                "late": dict(self.late_), "repeated": dict(self.repeated_),
                "backwards": dict(self.backwards_)}

    # ------------------------------------------------------------------ internals
    def _match(self, stamp_ns: int) -> Optional[_Open]:
        best, best_d = None, None
        for fr in self._open:
            d = abs(fr.stamp_ns - stamp_ns)
            if d <= self.slop_ns and (best_d is None or d < best_d):
                best, best_d = fr, d
        return best

    def _insert(self, fr: _Open) -> None:
        i = len(self._open)
        while i > 0 and self._open[i - 1].stamp_ns > fr.stamp_ns:
            i -= 1
        self._open.insert(i, fr)

    def _close_oldest(self) -> Optional[SyncedFrame]:
        """Close the oldest open frame: the frame to give out, or None when it is dropped (and
        dropped frames are not reported)."""
        fr = self._open.pop(0)
        self._closed_up_to = fr.stamp_ns  # frames close in stamp order
        missing = tuple(c for c in self.cameras if c not in fr.items)
        if missing:
            for c in missing:
                self.missing_[c] += 1
            if len(fr.items) < self.min_cameras:
                self.dropped_ += 1
                if not self.report_dropped:
                    return None
                present = tuple(c for c in self.cameras if c in fr.items)
                return SyncedFrame(fr.stamp_ns, {}, missing, dropped=True, present=present)
            self.partial_ += 1
        self.emitted_ += 1
        items = {c: fr.items[c] for c in self.cameras if c in fr.items}
        return SyncedFrame(fr.stamp_ns, items, missing)

    def _hopeless(self, fr: _Open) -> bool:
        """Every missing camera already sent a later stamp, so it will not send this one."""
        for c in self.cameras:
            if c not in fr.items:
                last = self._last[c]
                if last is None or last <= fr.stamp_ns + self.slop_ns:
                    return False
        return True

    def _settle(self, now_ns: int) -> List[Optional[SyncedFrame]]:
        out: List[Optional[SyncedFrame]] = []
        n = len(self.cameras)
        # a complete frame closes every older one first: nothing waits for a missing camera
        newest_complete = max((i for i, fr in enumerate(self._open) if len(fr.items) == n),
                              default=-1)
        for _ in range(newest_complete + 1):
            out.append(self._close_oldest())
        while self._open:
            fr = self._open[0]
            if (len(fr.items) == n or self._hopeless(fr)
                    or now_ns - fr.opened_ns >= self.timeout_ns):
                out.append(self._close_oldest())
            else:
                break
        return out

"""CameraHealth with the StampSynchronizer it follows: a camera that stops is lost once the
synchronizer has closed ``stale_frames`` frames without it (after its timeout), k of n goes on
meanwhile, the camera is back with its next frame, and the counts add up."""

import pytest

from voxpose_core.camera_health import CameraHealth
from voxpose_core.sync import StampSynchronizer

CAMS = ("a", "b", "c")
MS = 1_000_000
PERIOD = 33 * MS
TIMEOUT = 100 * MS


def run(frames, stopped=lambda f, c: False, k=2, stale=3):
    """Feed ``frames`` frames (camera order a, b, c, then a timer poll) through a synchronizer
    (timeout 100 ms, k of 3) and a CameraHealth; returns sync, health, the events by frame and
    the frames given out."""
    sync = StampSynchronizer(CAMS, slop_ns=MS, timeout_ns=TIMEOUT, min_cameras=k)
    health = CameraHealth(CAMS, stale_frames=stale)
    events, out = {}, []
    for f in range(frames):
        t = f * PERIOD
        closed = []
        for c in CAMS:
            if not stopped(f, c):
                health.on_image(c, t)
                closed += sync.add(c, t, f, t)
        closed += sync.poll(t + PERIOD - 1)
        out += closed
        ev = health.on_frames(closed, sync.missing_)
        if ev:
            events[f] = ev
    return sync, health, events, out


def test_a_camera_that_stops_is_lost_after_stale_frames_and_k_of_n_goes_on():
    sync, health, events, out = run(30, stopped=lambda f, c: c == "b" and f >= 10)
    lost = [(f, e) for f, evs in events.items() for e in evs if e.kind == "lost"]
    assert len(lost) == 1
    f, e = lost[0]
    assert e.camera == "b" and e.missing_run == 3
    # frames 10, 11, 12 lack b; each is closed by its timeout (100 ms after its first image,
    # at the poll three periods on): the third at frame 15
    assert f == 15
    assert health.lost_ == {"b"} and health.losses_["b"] == 1
    # k of n: every frame given out, those from 10 on with a and c only
    # (the last three still wait for their timeout)
    assert len(out) == 27 and sync.pending == 3 and sync.dropped_ == 0
    assert all(fr.missing == ("b",) for fr in out if fr.items["a"] >= 10)
    assert sync.partial_ == 17 and sync.missing_["b"] == 17


def test_recovery_without_restart_and_counts():
    stopped = lambda f, c: c == "c" and 5 <= f < 15  # noqa: E731
    sync, health, events, out = run(25, stopped=stopped)
    kinds = [(f, e.camera, e.kind) for f, evs in sorted(events.items()) for e in evs]
    assert kinds == [(10, "c", "lost"), (15, "c", "back")]  # frame 7 closed at 10, timeout
    assert health.lost_ == set() and health.losses_["c"] == 1 and health.recoveries_["c"] == 1
    assert health.received_ == {"a": 25, "b": 25, "c": 15}
    assert all(fr.complete for fr in out if fr.items["a"] >= 15)
    st = health.stats(25 * PERIOD, sync.stats())
    assert st["c"]["missing"] == 10 and st["c"]["lost"] is False and st["c"]["losses"] == 1
    assert st["a"]["missing"] == 0 and st["a"]["received"] == 25


def test_a_short_gap_is_not_a_loss():
    _, health, events, _ = run(20, stopped=lambda f, c: c == "a" and f in (4, 5))
    assert events == {} and health.losses_["a"] == 0


def test_dropped_frames_count_towards_the_run():
    # all of n (k = 3): the frames without b are dropped, never given out, yet they count
    sync, health, events, out = run(12, stopped=lambda f, c: c == "b" and f >= 4, k=3)
    assert sync.dropped_ == 5 and len(out) == 4  # frames 4..8 timed out by frame 11's poll
    assert [e.kind for evs in events.values() for e in evs] == ["lost"]
    assert health.lost_ == {"b"}


def test_rates_bad_images_and_silence():
    h = CameraHealth(CAMS, stale_frames=3, silent_ns=2000 * MS, rate_window=10)
    for i in range(10):
        h.on_image("a", i * PERIOD)
    h.on_bad("a")
    h.on_bad("a")
    assert h.rate_hz("a", 10 * PERIOD) == pytest.approx(1e9 / PERIOD)
    assert h.rate_hz("b", 10 * PERIOD) == 0.0  # never sent
    assert h.rate_hz("a", 9 * PERIOD + 2000 * MS) == 0.0  # silent for 2 s
    st = h.stats(10 * PERIOD)
    assert st["a"]["received"] == 10 and st["a"]["bad"] == 2 and "missing" not in st["a"]


def test_unknown_camera_and_bad_parameters_are_refused():
    h = CameraHealth(CAMS)
    with pytest.raises(KeyError, match="'z'"):
        h.on_image("z", 0)
    with pytest.raises(ValueError, match="stale_frames"):
        CameraHealth(CAMS, stale_frames=0)
    with pytest.raises(ValueError, match="at least one camera"):
        CameraHealth([])

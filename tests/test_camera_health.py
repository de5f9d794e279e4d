"""CameraHealth with the StampSynchronizer it follows: a camera that stops is lost once the
synchronizer has closed ``stale_frames`` frames without it (after its timeout), k of n goes on
meanwhile, the camera is back with its next frame, and the counts add up.

The events depend on the sequence of closed frames only, not on how it is batched: the same
frames one at a time, all at once or split anywhere give the same events (an outage that opens
and closes within one batch, behind a slow carve, is lost then back; a camera back in the batch
that closed its older missing frames is not lost again)."""

import random

import pytest
from hypothesis import given, settings, strategies as st

from voxpose_core.camera_health import CameraHealth, HealthEvent
from voxpose_core.sync import StampSynchronizer, SyncedFrame

CAMS = ("a", "b", "c")
MS = 1_000_000
PERIOD = 33 * MS
TIMEOUT = 100 * MS


def run(frames, stopped=lambda f, c: False, k=2, stale=3):
    """Feed ``frames`` frames (camera order a, b, c, then a timer poll) through a synchronizer
    (timeout 100 ms, k of 3) and a CameraHealth; returns sync, health, the events by frame and
    the frames given out."""
    sync = StampSynchronizer(CAMS, slop_ns=MS, timeout_ns=TIMEOUT, min_cameras=k,
                             report_dropped=True)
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
        out += [fr for fr in closed if not fr.dropped]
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


# ---------------------------------------------------------------------- batching does not matter
def closed_frames(presence, cams=CAMS, k=1):
    """The frames a synchronizer closes (report_dropped) for ``presence``: one set of cameras
    per frame, in stamp order; fewer than ``k`` cameras: dropped."""
    out = []
    for f, have in enumerate(presence):
        missing = tuple(c for c in cams if c not in have)
        present = tuple(c for c in cams if c in have)
        if len(have) < k:
            out.append(SyncedFrame(f * PERIOD, {}, missing, dropped=True, present=present))
        else:
            out.append(SyncedFrame(f * PERIOD, {c: f for c in present}, missing))
    return out


def expected_events(presence, stale, cams=CAMS):
    """The specification, frame by frame: lost at the stale-th frame in a row without the
    camera, back at the next frame with it; within a frame in rig order."""
    run, lost, out = {c: 0 for c in cams}, set(), []
    for f, have in enumerate(presence):
        for c in cams:
            if c in have:
                run[c] = 0
                if c in lost:
                    lost.discard(c)
                    out.append(HealthEvent(c, "back", 0, f * PERIOD))
            else:
                run[c] += 1
                if run[c] == stale and c not in lost:
                    lost.add(c)
                    out.append(HealthEvent(c, "lost", stale, f * PERIOD))
    return out


def feed_batches(frames, cuts, stale, cams=CAMS):
    """Hand ``frames`` to a CameraHealth in batches split at ``cuts`` (with the synchronizer's
    running missing counts); returns the events and the health."""
    health = CameraHealth(cams, stale_frames=stale)
    missing = {c: 0 for c in cams}
    events, bounds = [], [0, *sorted(set(cuts)), len(frames)]
    for a, b in zip(bounds, bounds[1:]):
        batch = frames[a:b]
        for fr in batch:
            for c in fr.missing:
                missing[c] += 1
        events += health.on_frames(batch, dict(missing))
    return events, health


def batchings(n, rng):
    """Cut points: one frame at a time, all at once, and a few random splits."""
    yield list(range(1, n))
    yield []
    for _ in range(6):
        yield rng.sample(range(1, n), rng.randint(0, max(0, n - 1))) if n > 1 else []


def assert_batching_does_not_matter(presence, stale, k, rng):
    frames = closed_frames(presence, k=k)
    want = expected_events(presence, stale)
    for cuts in batchings(len(frames), rng):
        got, health = feed_batches(frames, cuts, stale)
        assert got == want, cuts
        for c in CAMS:
            kinds = [e.kind for e in got if e.camera == c]
            assert kinds == ["lost", "back"] * (len(kinds) // 2) + ["lost"] * (len(kinds) % 2)
            assert health.losses_[c] == kinds.count("lost")
            assert health.recoveries_[c] == kinds.count("back")
            assert (c in health.lost_) == (kinds[-1:] == ["lost"])


def test_an_outage_within_one_batch_is_lost_then_back():
    # b is missing from frames 3..10 (dropped: all of n), back at 11; every batching
    presence = [set(CAMS) - ({"b"} if 3 <= f <= 10 else set()) for f in range(14)]
    frames = closed_frames(presence, k=3)
    want = [HealthEvent("b", "lost", 3, 5 * PERIOD), HealthEvent("b", "back", 0, 11 * PERIOD)]
    assert expected_events(presence, 3) == want
    for cuts in ([], [3], [11], [3, 11], [12], list(range(1, 14))):
        got, health = feed_batches(frames, cuts, 3)
        assert got == want, cuts
        assert health.losses_["b"] == health.recoveries_["b"] == 1 and not health.lost_


def test_back_in_the_batch_that_closed_its_older_missing_frames_is_not_lost_again():
    # lost at frame 4 (its own batch), then one batch with more frames without it and its return
    presence = [set(CAMS) - ({"c"} if 2 <= f <= 8 else set()) for f in range(12)]
    got, health = feed_batches(closed_frames(presence, k=3), [5], 3)
    assert [(e.camera, e.kind, e.stamp_ns // PERIOD) for e in got] == [("c", "lost", 4),
                                                                       ("c", "back", 9)]
    assert health.losses_["c"] == 1 and health.recoveries_["c"] == 1 and not health.lost_


def test_batching_does_not_matter_seeded():
    rng = random.Random(20261213)
    for _ in range(300):
        n = rng.randint(0, 40)
        p_gone = rng.choice((0.1, 0.3, 0.6))
        presence, down = [], set()
        for _f in range(n):  # outages of random length, as cameras stop and come back
            for c in CAMS:
                if rng.random() < p_gone / 4:
                    down ^= {c}
            presence.append(set(CAMS) - down)
        assert_batching_does_not_matter(presence, rng.randint(1, 5), rng.randint(1, 3), rng)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.sets(st.sampled_from(CAMS)), max_size=40), st.integers(1, 5),
       st.integers(1, 3), st.randoms(use_true_random=False))
def test_batching_does_not_matter_hypothesis(presence, stale, k, rng):
    assert_batching_does_not_matter(presence, stale, k, rng)


@st.composite
def streams(draw, max_frames=30):
    """Each camera delivers a subset of frames 0..F-1 in order (outages of any length), the
    cameras' messages interleaved at random, with timer polls at random points."""
    n_frames = draw(st.integers(1, max_frames))
    delivered = {c: sorted(draw(st.sets(st.integers(0, n_frames - 1)))) for c in CAMS}
    queues = {c: list(fs) for c, fs in delivered.items()}
    order = []
    while any(queues.values()):
        c = draw(st.sampled_from([c for c, q in queues.items() if q]))
        order.append((c, queues[c].pop(0), draw(st.booleans())))
    return n_frames, delivered, order


@settings(max_examples=200, deadline=None, derandomize=True)
@given(streams(), st.integers(1, 3), st.integers(1, 4))
def test_through_the_synchronizer_the_events_follow_the_frames_whatever_the_arrival(
        s, k, stale):
    """Whatever order the messages arrive in (so whatever batches the synchronizer closes its
    frames in), the events are those of the frames in stamp order."""
    n_frames, delivered, order = s
    sync = StampSynchronizer(CAMS, timeout_ns=10**15, min_cameras=k, max_pending=n_frames + 1,
                             report_dropped=True)
    health = CameraHealth(CAMS, stale_frames=stale)
    events = []
    for i, (c, f, poll) in enumerate(order):
        events += health.on_frames(sync.add(c, f * PERIOD, f, i), sync.missing_)
        if poll:
            events += health.on_frames(sync.poll(i), sync.missing_)
    events += health.on_frames(sync.flush(), sync.missing_)
    have = [{c for c in CAMS if f in delivered[c]} for f in range(n_frames)]
    closed = [cams for cams in have if cams]  # a frame nobody sent never opens
    stamps = [f * PERIOD for f, cams in enumerate(have) if cams]
    want = [HealthEvent(e.camera, e.kind, e.missing_run, stamps[e.stamp_ns // PERIOD])
            for e in expected_events(closed, stale)]
    assert events == want


def test_a_slow_carve_backlog_reports_the_outage_it_hides():
    """All of n, b missing from frames 8..15: behind a slow carve the backlog arrives at once,
    b's frame 16 last, so one message closes the eight dropped frames and the complete one."""
    sync = StampSynchronizer(CAMS, slop_ns=MS, timeout_ns=TIMEOUT, report_dropped=True)
    health = CameraHealth(CAMS, stale_frames=3)
    events, carved = [], []
    for f in range(24):
        for c in CAMS:
            if c == "b" and 8 <= f <= 16:
                continue
            closed = sync.add(c, f * PERIOD, f, 0)
            carved += [fr for fr in closed if not fr.dropped]
            events += health.on_frames(closed, sync.missing_)
        if f == 16:  # b's frame 16 arrives last: it closes frames 8..16 in one batch
            closed = sync.add("b", 16 * PERIOD, 16, 0)
            assert [fr.dropped for fr in closed] == [True] * 8 + [False]
            carved += [fr for fr in closed if not fr.dropped]
            events += health.on_frames(closed, sync.missing_)
    assert events == [HealthEvent("b", "lost", 3, 10 * PERIOD),
                      HealthEvent("b", "back", 0, 16 * PERIOD)]
    assert [fr.stamp_ns // PERIOD for fr in carved] == [f for f in range(24) if not 8 <= f <= 15]
    assert sync.dropped_ == 8 and sync.missing_["b"] == 8


def test_frames_left_out_are_refused():
    """A synchronizer that does not report its dropped frames cannot be followed exactly: the
    missing counts show it, and on_frames says so instead of guessing."""
    sync = StampSynchronizer(CAMS, timeout_ns=10**12)  # report_dropped=False
    health = CameraHealth(CAMS, stale_frames=3)
    closed = []
    for f in range(3):
        for c in ("a", "c") if f == 1 else CAMS:
            closed += sync.add(c, f * PERIOD, f, 0)
    assert sync.dropped_ == 1 and len(closed) == 2
    with pytest.raises(ValueError, match="report_dropped=True"):
        health.on_frames(closed, sync.missing_)

"""voxpose_core.sync: the stamp synchronizer, by examples and by hypothesis properties."""

import pytest
from hypothesis import given, settings, strategies as st

from voxpose_core.sync import StampSynchronizer

CAMS = ("cam0", "cam1", "cam2")
MS = 1_000_000


def feed(sync, events):
    """events: (camera, stamp, now) -> every frame given out, in order."""
    out = []
    for cam, stamp, now in events:
        out += sync.add(cam, stamp, (cam, stamp), now)
    return out


# ---------------------------------------------------------------------- examples
def test_complete_frame_emitted_when_last_camera_arrives():
    s = StampSynchronizer(CAMS, slop_ns=0, timeout_ns=100 * MS)
    assert s.add("cam0", 10, "a", 0) == []
    assert s.add("cam1", 10, "b", 1) == []
    (fr,) = s.add("cam2", 10, "c", 2)
    assert fr.stamp_ns == 10 and fr.complete and fr.items == {"cam0": "a", "cam1": "b",
                                                              "cam2": "c"}
    assert s.pending == 0 and s.emitted_ == 1 and s.dropped_ == 0


def test_slop_pairs_nearby_stamps_and_separates_far_ones():
    s = StampSynchronizer(("a", "b"), slop_ns=2 * MS, timeout_ns=10**9)
    assert s.add("a", 100 * MS, 1, 0) == []
    (fr,) = s.add("b", 101 * MS, 2, 0)
    assert fr.stamp_ns == 100 * MS and fr.items == {"a": 1, "b": 2}
    assert s.add("a", 200 * MS, 3, 0) == []
    assert s.add("b", 203 * MS, 4, 0) == []  # 3 ms > slop: its own frame
    assert s.pending == 1  # the frame at 200 ms was closed: b went past it
    assert s.dropped_ == 1 and s.missing_ == {"a": 0, "b": 1}


def test_missing_camera_does_not_stall_the_others():
    s = StampSynchronizer(CAMS, timeout_ns=10**12)
    out = feed(s, [("cam0", 1, 0), ("cam1", 1, 0),            # cam2 loses frame 1
                   ("cam0", 2, 0), ("cam1", 2, 0), ("cam2", 2, 0)])
    assert [f.stamp_ns for f in out] == [2]
    assert s.dropped_ == 1 and s.missing_["cam2"] == 1 and s.pending == 0


def test_late_camera_message_for_a_closed_frame_is_counted():
    s = StampSynchronizer(("a", "b"), timeout_ns=10**12)
    feed(s, [("a", 1, 0), ("a", 2, 0), ("b", 2, 0)])
    assert s.add("b", 1, "late", 0) == []
    assert s.late_ == {"a": 0, "b": 1} and s.pending == 0


def test_timeout_drops_or_emits_k_of_n():
    s = StampSynchronizer(CAMS, timeout_ns=50 * MS)
    feed(s, [("cam0", 1, 0), ("cam1", 1, 10 * MS)])
    assert s.poll(49 * MS) == []
    assert s.poll(50 * MS) == [] and s.dropped_ == 1 and s.missing_["cam2"] == 1

    k = StampSynchronizer(CAMS, timeout_ns=50 * MS, min_cameras=2)
    feed(k, [("cam0", 1, 0), ("cam1", 1, 10 * MS)])
    (fr,) = k.poll(60 * MS)
    assert fr.missing == ("cam2",) and set(fr.items) == {"cam0", "cam1"}
    assert k.partial_ == 1 and k.emitted_ == 1 and k.dropped_ == 0


def test_repeated_and_backwards_stamps_are_counted():
    s = StampSynchronizer(("a", "b"), timeout_ns=10**12)
    feed(s, [("a", 5, 0), ("a", 5, 0)])
    assert s.repeated_["a"] == 1
    feed(s, [("a", 3, 0)])
    assert s.backwards_["a"] == 1
    (fr,) = s.add("b", 5, "b5", 0)
    assert fr.items == {"a": ("a", 5), "b": "b5"}  # the first message of a is kept


def test_max_pending_bounds_memory():
    s = StampSynchronizer(("a", "b"), timeout_ns=10**12, max_pending=4)
    for t in range(100):
        s.add("a", t, t, 0)  # b never comes
        assert s.pending <= 4
    assert s.dropped_ == 96


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="min_cameras"):
        StampSynchronizer(CAMS, min_cameras=4)
    with pytest.raises(ValueError, match="duplicate"):
        StampSynchronizer(("a", "a"))
    with pytest.raises(ValueError, match="slop"):
        StampSynchronizer(CAMS, slop_ns=-1)
    with pytest.raises(KeyError, match="cam9"):
        StampSynchronizer(CAMS).add("cam9", 1, None, 0)


def test_flush_closes_everything():
    s = StampSynchronizer(CAMS, timeout_ns=10**12, min_cameras=1)
    feed(s, [("cam0", 1, 0), ("cam1", 2, 0)])
    out = s.flush()
    assert [f.stamp_ns for f in out] == [1, 2] and s.pending == 0


def test_report_dropped_gives_the_dropped_frames_in_their_place():
    s = StampSynchronizer(CAMS, timeout_ns=10**12, report_dropped=True)
    out = feed(s, [("cam0", 1, 0), ("cam1", 1, 0),            # frame 1 lacks cam2
                   ("cam0", 2, 0), ("cam0", 3, 0),            # frame 2 has cam0 only
                   ("cam1", 3, 0), ("cam2", 3, 0)])           # frame 3 complete: closes 1, 2
    assert [(f.stamp_ns, f.dropped, f.present, f.missing, f.items) for f in out] == [
        (1, True, ("cam0", "cam1"), ("cam2",), {}),
        (2, True, ("cam0",), ("cam1", "cam2"), {}),
        (3, False, CAMS, (), {c: (c, 3) for c in CAMS})]
    assert s.emitted_ == 1 and s.dropped_ == 2 and s.partial_ == 0
    s.add("cam0", 4, "x", 0)
    (fr,) = s.poll(10**12)  # a timed out frame too
    assert fr.dropped and fr.present == ("cam0",) and s.dropped_ == 3
    s.add("cam1", 5, "y", 0)
    (fr,) = s.flush()
    assert fr.dropped and fr.stamp_ns == 5 and fr.missing == ("cam0", "cam2")
    # without report_dropped (the default) the same messages give the complete frame only
    d = StampSynchronizer(CAMS, timeout_ns=10**12)
    out = feed(d, [("cam0", 1, 0), ("cam1", 1, 0), ("cam0", 2, 0), ("cam0", 3, 0),
                   ("cam1", 3, 0), ("cam2", 3, 0)])
    assert [(f.stamp_ns, f.dropped, f.present) for f in out] == [(3, False, CAMS)]
    assert d.dropped_ == 2 and d.missing_ == {"cam0": 0, "cam1": 1, "cam2": 2}


# ---------------------------------------------------------------------- properties
@st.composite
def camera_streams(draw, n_cams=3, max_frames=25):
    """Frames 0..F-1 (stamps 100 ms apart, per-camera jitter <= slop), each camera delivering
    a random subset in order, the cameras' streams interleaved at random."""
    n_frames = draw(st.integers(1, max_frames))
    jitter = draw(st.integers(0, 3))
    delivered = {c: [f for f in range(n_frames) if draw(st.booleans()) or draw(st.booleans())]
                 for c in range(n_cams)}
    offsets = {c: draw(st.integers(-jitter, jitter)) for c in range(n_cams)}
    queues = {c: list(fs) for c, fs in delivered.items()}
    order = []
    while any(queues.values()):
        c = draw(st.sampled_from([c for c, q in queues.items() if q]))
        f = queues[c].pop(0)
        order.append((c, f * 100 * MS + offsets[c] * MS, f))
    return n_frames, jitter, delivered, order


@settings(max_examples=150, deadline=None)
@given(camera_streams(), st.integers(1, 3))
def test_every_complete_set_emitted_exactly_once(streams, k):
    n_frames, jitter, delivered, order = streams
    s = StampSynchronizer(range(3), slop_ns=2 * jitter * MS, timeout_ns=10**15, min_cameras=k,
                          max_pending=n_frames + 1)
    out = []
    for i, (c, stamp, f) in enumerate(order):
        out += s.add(c, stamp, (c, f), now_ns=i)
    out += s.flush()
    have = {f: {c for c in range(3) if f in delivered[c]} for f in range(n_frames)}
    frames_out = [{v[1] for v in fr.items.values()} for fr in out]
    assert all(len(fs) == 1 for fs in frames_out)  # never mixes two frames
    got = [fs.pop() for fs in frames_out]
    assert len(got) == len(set(got))  # nothing emitted twice
    expected = sorted(f for f, cams in have.items() if len(cams) >= k)
    assert got == expected  # every set of k or more, once, in stamp order
    for fr, f in zip(out, got):
        assert set(fr.items) == have[f] and all(fr.items[c] == (c, f) for c in fr.items)
        assert set(fr.missing) == set(range(3)) - have[f]
    assert s.emitted_ == len(expected)
    assert s.dropped_ == sum(1 for cams in have.values() if 0 < len(cams) < k)
    assert s.missing_ == {c: sum(1 for cams in have.values() if cams and c not in cams)
                          for c in range(3)}


@settings(max_examples=150, deadline=None)
@given(camera_streams(), st.integers(1, 3), st.integers(0, 2))
def test_report_dropped_gives_every_closed_frame_once_in_stamp_order(streams, k, poll_every):
    """With report_dropped every frame that opened comes out once, in stamp order, whatever the
    interleaving: the dropped ones (fewer than k) flagged and empty, their cameras in
    ``present``; the frames to use are the same as without report_dropped."""
    n_frames, jitter, delivered, order = streams
    kw = dict(slop_ns=2 * jitter * MS, timeout_ns=10**15, min_cameras=k,
              max_pending=n_frames + 1)
    s, plain = StampSynchronizer(range(3), report_dropped=True, **kw), StampSynchronizer(
        range(3), **kw)
    out, used = [], []
    for i, (c, stamp, f) in enumerate(order):
        out += s.add(c, stamp, (c, f), now_ns=i)
        used += plain.add(c, stamp, (c, f), now_ns=i)
        if poll_every and i % poll_every == 0:
            out += s.poll(i)
            used += plain.poll(i)
    out += s.flush()
    used += plain.flush()
    have = {f: {c for c in range(3) if f in delivered[c]} for f in range(n_frames)}
    opened = [f for f in range(n_frames) if have[f]]
    assert len(out) == len(opened)
    stamps = [fr.stamp_ns for fr in out]
    assert stamps == sorted(set(stamps))
    for fr, f in zip(out, opened):
        assert set(fr.present) == have[f] and set(fr.missing) == set(range(3)) - have[f]
        assert fr.dropped == (len(have[f]) < k)
        assert fr.items == ({} if fr.dropped else {c: (c, f) for c in have[f]})
    assert [(fr.stamp_ns, fr.items) for fr in out if not fr.dropped] == [
        (fr.stamp_ns, fr.items) for fr in used]
    assert sum(fr.dropped for fr in out) == s.dropped_ == plain.dropped_
    assert s.missing_ == plain.missing_ == {c: sum(c in fr.missing for fr in out)
                                            for c in range(3)}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from("abc"), st.integers(0, 40), st.integers(0, 200)),
                max_size=150),
       st.integers(0, 3), st.integers(1, 60), st.integers(1, 8), st.integers(1, 3))
def test_arbitrary_input_bounded_and_never_twice(events, slop, timeout, max_pending, k):
    """Any stamps, repeats, backwards stamps and clocks: memory stays bounded, stamps go out
    strictly increasing, no message is given out twice, every frame is accounted for; every
    message given out went in under ``joined_`` = the stamp of the frame it comes out in."""
    s = StampSynchronizer("abc", slop_ns=slop, timeout_ns=timeout, min_cameras=k,
                          max_pending=max_pending)
    out, seen, joined, unjoined = [], set(), {}, 0
    for i, (c, stamp, now) in enumerate(events):
        counted = sum(s.late_.values()) + sum(s.repeated_.values())
        out += s.add(c, stamp, i, now)
        if s.joined_ is None:
            unjoined += 1
            assert sum(s.late_.values()) + sum(s.repeated_.values()) == counted + 1
        else:
            joined[i] = s.joined_
        assert s.pending <= max_pending
        if i % 7 == 0:
            out += s.poll(now)
    out += s.flush()
    stamps = [f.stamp_ns for f in out]
    assert stamps == sorted(set(stamps))
    for fr in out:
        assert len(fr.items) >= k
        for c, i in fr.items.items():
            assert events[i][0] == c and abs(events[i][1] - fr.stamp_ns) <= slop
            assert i not in seen and joined[i] == fr.stamp_ns
            seen.add(i)
    assert unjoined == sum(s.late_.values()) + sum(s.repeated_.values())
    assert s.emitted_ == len(out)
    n = len(events)
    counted = sum(sum(d.values()) for d in (s.late_, s.repeated_))
    assert len(seen) + counted + s.dropped_ <= n  # every message used, counted or dropped

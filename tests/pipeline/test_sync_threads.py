"""The offset search on several threads (wandcal.sync.threads): the camera pairs of a round at
once, a pair alone with its candidates' chunks at once; every result equal to one thread's.

Threads are proved to run at once by a barrier of two parties in the spied tasks: tasks run one
after the other would each wait for the other alone and time out (BrokenBarrierError), so a
search whose threads were silently off fails here."""

import threading

import numpy as np
import pytest

import wandcal.sync.epipolar as epipolar
import wandcal.sync.offsets as offsets
import wandcal.sync.threads as threads
from wandcal.sync.offsets import OffsetConfig, estimate_offsets, estimate_pair_offset
from wandcal.renders.presets import ci_small
from wandcal.renders.render import plan_session
from tests.pipeline.test_sync import _plan, _spoil, _windows

BARRIER_S = 20.0
"""Seconds a spied task waits for its partner: far above a pair search (tens of ms) on a
loaded machine, so only tasks that never overlap break the barrier."""


def _known_offsets():
    """test_sync's 4 ci-small cameras at offsets 0, +50, -50, +37 (dropped frames, blanked
    markers, A/C swapped in a few frames): ``(names, slots, uvs, config)``; one round of 3 pairs."""
    rng = np.random.default_rng(1)
    tracks = {n: _spoil(rng, f, uv) for n, (f, uv) in _windows(_plan(), [0, 50, -50, 37]).items()}
    return list(tracks), [t[0] for t in tracks.values()], [t[1] for t in tracks.values()], {}


def _chained():
    """test_sync's cameras of which cam2 shares too few frames with the reference cam0 and is
    placed through cam1: a round of 2 pairs, then one of 1 (``max_offset_frames`` 250)."""
    obs = plan_session(ci_small(), 400, np.random.default_rng(4)).observations()
    spans = {"cam0": (0, 220), "cam1": (120, 320), "cam2": (210, 400)}
    names = list(spans)
    uvs = [obs.uv[obs.index(n), a:b] for n, (a, b) in spans.items()]
    return names, [np.arange(b - a) for a, b in spans.values()], uvs, {"max_offset_frames": 250}


def _in_pool() -> bool:
    return threading.current_thread().name.startswith("wandcal-sync")


class _Spy:
    """Wraps a function: records each call's thread and ``threads`` argument (``threads_arg`` of
    the call's arguments) and the most calls in progress at once (``most_at_once``), and makes
    the first two calls for which ``meet()`` holds (default: any) wait for each other at a
    barrier: they must run at once."""

    def __init__(self, fn, threads_arg=lambda args, kwargs: None, meet=lambda: True):
        self.fn, self.threads_arg, self.meet = fn, threads_arg, meet
        self.barrier = threading.Barrier(2, timeout=BARRIER_S)
        self.calls, self.met, self.lock = [], 0, threading.Lock()
        self.at_once = self.most_at_once = 0

    def __call__(self, *args, **kwargs):
        with self.lock:
            self.calls.append((threading.get_ident(), self.threads_arg(args, kwargs)))
            wait = self.meet() and self.met < 2
            self.met += wait
            self.at_once += 1
            self.most_at_once = max(self.most_at_once, self.at_once)
        try:
            if wait:
                self.barrier.wait()
            return self.fn(*args, **kwargs)
        finally:
            with self.lock:
                self.at_once -= 1


def _threads_arg(args, kwargs) -> int:
    """The chunk threads of a _pair_offset call (its 6th argument, default 1)."""
    return args[5] if len(args) > 5 else kwargs.get("threads", 1)


@pytest.mark.parametrize("case,n_threads,chunk_threads", [
    # 3 pairs on 2 or 3 threads: whole pairs at once; on 6: 2 chunk threads each
    (_known_offsets, 2, [1, 1, 1]),
    (_known_offsets, 6, [2, 2, 2]),
    # a round of 2 pairs then 1 on 4 threads: 2 chunk threads each, then 4
    (_chained, 4, [2, 2, 4]),
])
def test_pairs_of_a_round_run_at_once_with_the_same_results(monkeypatch, case, n_threads, chunk_threads):
    """Every CameraOffset and PairOffset (every field, confidences exactly) equal to one
    thread's; the pairs of a round run at once (the barrier) on as many threads as asked, the
    chunk threads of each as the split says (no more threads at once than asked)."""
    names, slots, uvs, config = case()
    want = estimate_offsets(names, slots, uvs, OffsetConfig(**config, threads=1))
    spy = _Spy(offsets._pair_offset, _threads_arg)
    monkeypatch.setattr(offsets, "_pair_offset", spy)
    got = estimate_offsets(names, slots, uvs, OffsetConfig(**config, threads=n_threads))
    assert got == want
    assert [t for _, t in spy.calls] == chunk_threads
    assert len({ident for ident, _ in spy.calls[:2]}) == 2


def test_default_threads_are_the_cores_available(monkeypatch):
    """``threads`` 0 (the default) runs on :func:`available_cores` (here made 2): the round's
    pairs at once, the same results as one thread."""
    names, slots, uvs, _ = _known_offsets()
    want = estimate_offsets(names, slots, uvs, OffsetConfig(threads=1))
    monkeypatch.setattr(offsets, "available_cores", lambda: 2)
    spy = _Spy(offsets._pair_offset, _threads_arg)
    monkeypatch.setattr(offsets, "_pair_offset", spy)
    assert estimate_offsets(names, slots, uvs) == want
    assert [t for _, t in spy.calls] == [1, 1, 1]


def test_one_pair_fits_its_chunks_at_once_with_the_same_results(monkeypatch):
    """A 2-camera search (one pair, offset +37) on 2 threads: the coarse scan's chunks are fitted
    at once (the barrier in the chunk fits on the pool's threads), never more than 2 at once
    (counted, not by thread identity: the quick and the coarse scan each make a pool, whose
    threads may or may not reuse the last one's identities), the PairOffset is one thread's in
    every field, and the label-free path's (chunks through epipolar_inlier_counts) likewise."""
    (fi, ui), (fj, uj) = [_spoil(np.random.default_rng(1), f, uv) for f, uv in
                          _windows(_plan(), [0, 37, 0, 0]).values()][:2]
    for label_free in (False, True):
        want = estimate_pair_offset(fi, ui, fj, uj, OffsetConfig(threads=1), label_free=label_free)
        spy = _Spy(epipolar._robust_fit, meet=_in_pool)
        monkeypatch.setattr(epipolar, "_robust_fit", spy)
        assert estimate_pair_offset(fi, ui, fj, uj, OffsetConfig(threads=2), label_free=label_free) == want
        monkeypatch.undo()
        assert spy.met == 2 and spy.most_at_once == 2
        assert want.reliable or label_free
        assert want.offset_frames == 37 or label_free


def test_chunks_on_threads_give_one_threads_counts(monkeypatch):
    """lifted_inlier_counts of 201 candidate offsets (the coarse scan) in chunks of two sets' pairs
    (101 chunks, the last of one set) on 1, 2 and 3 threads: equal counts; each chunk fitted
    once, on the pool's threads."""
    (fi, ui), (fj, uj) = [_spoil(np.random.default_rng(1), f, uv) for f, uv in
                          _windows(_plan(), [0, 37, 0, 0]).values()][:2]
    ti, tj = offsets._check_track(fi, ui, "i"), offsets._subsample(offsets._check_track(fj, uj, "j"), 200)
    monkeypatch.setattr(epipolar, "CHUNK_PAIRS", 2 * 3 * tj.slots.size)
    cand = np.arange(-100, 101)
    want, _ = offsets._scores(ti, tj, cand, 2.0, False, threads=1)
    for n in (2, 3):
        spy = _Spy(epipolar._robust_fit, meet=_in_pool)
        monkeypatch.setattr(epipolar, "_robust_fit", spy)
        got, _ = offsets._scores(ti, tj, cand, 2.0, False, threads=n)
        monkeypatch.setattr(epipolar, "_robust_fit", spy.fn)
        np.testing.assert_array_equal(got, want)
        assert len(spy.calls) == 101 and spy.met == 2
        assert 2 <= len({ident for ident, _ in spy.calls} - {threading.get_ident()}) <= n
    assert cand[np.argmax(want)] == 37


def test_pair_split_never_runs_more_threads_than_asked(monkeypatch):
    """_pair_offsets of P pairs on T threads: the pairs on min(T, P) threads, each with T // P
    chunk threads (at least 1); pools of at most T threads, none for one thread or one pair;
    results in the order of the jobs."""
    pools = []

    class Pool(threads.ThreadPoolExecutor):
        def __init__(self, n, **kwargs):
            pools.append(n)
            super().__init__(n, **kwargs)

    monkeypatch.setattr(threads, "ThreadPoolExecutor", Pool)
    monkeypatch.setattr(offsets, "_pair_offset", lambda ci, cj, config, names, label_free, t=1: (names, t))
    for P, T, chunk, pool in [(5, 2, [1] * 5, [2]), (2, 4, [2, 2], [2]), (2, 5, [2, 2], [2]), (1, 2, [2], []),
                              (4, 1, [1] * 4, []), (7, 3, [1] * 7, [3]), (0, 2, [], [])]:
        pools.clear()
        jobs = [(None, None, ("c0", f"c{k}")) for k in range(1, P + 1)]
        out = offsets._pair_offsets(jobs, OffsetConfig(), False, T)
        assert [n for n, _ in out] == [j[2] for j in jobs] and [t for _, t in out] == chunk, (P, T, out)
        assert pools == pool, (P, T, pools)


def test_thread_map_order_errors_and_no_thread_left():
    """Results in the order given; the first task (in that order) that raises, raises its own
    exception object; no pool thread is alive afterwards; one thread or one item runs in the
    caller's thread."""
    caller = threading.get_ident()
    assert threads.thread_map(lambda x: (x, threading.get_ident()), [7], 4) == [(7, caller)]
    assert threads.thread_map(lambda x: threading.get_ident(), range(3), 1) == [caller] * 3
    assert threads.thread_map(lambda x: x * x, range(20), 3) == [x * x for x in range(20)]
    errors = {3: ValueError("camera c3: slots must be strictly increasing"), 5: KeyError("c5")}

    def task(x):
        if x in errors:
            raise errors[x]
        return x

    with pytest.raises(ValueError) as e:
        threads.thread_map(task, range(8), 2)
    assert e.value is errors[3]
    assert not any(t.name.startswith("wandcal-sync") for t in threading.enumerate())


def test_errors_of_a_pair_propagate_unchanged(monkeypatch):
    """An exception in a round's pair search reaches the caller of estimate_offsets as it is,
    on one thread or several."""
    names, slots, uvs, _ = _known_offsets()
    real = offsets._pair_offset

    def failing(cam_i, cam_j, config, pair, label_free, t=1):
        if pair[1] == names[2]:
            raise ValueError(f"camera {pair[1]}: no wand")
        return real(cam_i, cam_j, config, pair, label_free, t)

    monkeypatch.setattr(offsets, "_pair_offset", failing)
    for n in (1, 2, 3):
        with pytest.raises(ValueError, match=f"^camera {names[2]}: no wand$"):
            estimate_offsets(names, slots, uvs, OffsetConfig(threads=n))


def test_available_cores(monkeypatch):
    """The process's affinity where the platform has one, else cpu_count, at least 1."""
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: {0, 2, 5}, raising=False)
    assert threads.available_cores() == 3
    monkeypatch.delattr(threads.os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(threads.os, "cpu_count", lambda: 6)
    assert threads.available_cores() == 6
    monkeypatch.setattr(threads.os, "cpu_count", lambda: None)
    assert threads.available_cores() == 1


def test_end_labels_in_chunks_and_threads_as_in_one_batch(monkeypatch):
    """fit_end_labels of a 2-marker wand's 41 candidate offsets (ci-small, +37 frames, B blanked,
    0.2 px noise, ends swapped per stretch of ~40 frames): in chunks of one set, on 1 and 2
    threads, the distances equal one batch's exactly, though the sets then stop refitting each
    when its own labelling settles (measured: 266 refits of single sets, against 9 of all 41
    in one batch); the 2 threads run at once (the barrier)."""
    rng = np.random.default_rng(3)
    tracks = []
    for f, uv in list(_windows(_plan(), [0, 37, 0, 0], n_own=200).values())[:2]:
        uv = uv.copy()
        uv[:, 1] = np.nan
        uv += rng.normal(0, 0.2, uv.shape)
        seg = np.cumsum(rng.random(uv.shape[0]) < 1 / 40)
        flip = (rng.random(seg.max() + 1) < 0.5)[seg]
        uv[flip] = uv[flip][:, ::-1]
        tracks.append(offsets._check_track(f, uv, "x"))
    ti, tj = tracks
    a, _ = offsets._paired_frames(ti.slots, ti.uv, tj.slots, np.arange(17, 58))
    b = np.broadcast_to(tj.uv, a.shape)
    monkeypatch.setattr(epipolar, "CHUNK_PAIRS", 10**9)
    want = epipolar.fit_end_labels(a, b, 2.0, ti.T, tj.T)
    monkeypatch.setattr(epipolar, "CHUNK_PAIRS", 6 * a.shape[1])  # one set a chunk
    for n in (1, 2):
        spy = _Spy(epipolar._end_fit, threads_arg=lambda args, kwargs: args[0][4].shape[0],  # its sets (ok)
                   meet=_in_pool if n > 1 else lambda: False)
        monkeypatch.setattr(epipolar, "_end_fit", spy)
        got = epipolar.fit_end_labels(a, b, 2.0, ti.T, tj.T, threads=n)
        monkeypatch.setattr(epipolar, "_end_fit", spy.fn)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        assert {k for _, k in spy.calls} == {1} and 41 < len(spy.calls) < 41 * (1 + epipolar.LABEL_ROUNDS)
        assert spy.met == (2 if n > 1 else 0)

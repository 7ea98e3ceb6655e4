"""A 2-marker wand's ends labelled alike in every camera: which end is A, decided by epipolar votes.

Each camera's tracking (:func:`wandcal.detectors.two_marker.identify_two_marker`) cuts its wand
frames into *segments* whose labelling is consistent within but arbitrary across them. With the
cameras matched in time (whole-frame offsets found label-free,
:func:`wandcal.sync.offsets.estimate_offsets` with ``label_free``), every pair of cameras is
fitted one epipolar geometry over its shared frames, each frame's labelling free
(:func:`wandcal.sync.epipolar.fit_end_labels`). A shared frame then *votes*: its ends pair as
labelled, or swapped, when one pairing fits the geometry and the other clearly does not
(:data:`VOTE_PX`, :data:`VOTE_RATIO`); the wand lying along an epipolar line votes nothing.

The votes of a segment of camera i and one of camera j make an edge between them: same or
swapped, by majority, kept when :data:`MIN_EDGE_VOTES` agree and at most :data:`MAX_EDGE_DISSENT`
of the votes dissent. A maximum-weight spanning forest over the segments (weight: agreeing minus
dissenting votes) fixes each segment's flip relative to its tree's root (a two-colouring by
agreement), then each segment takes the flip most of its edges agree with (:data:`ICM_ROUNDS`).
Every tree that spans two cameras or more with :data:`MIN_COMPONENT_WEIGHT` is kept, each with
its own orientation (its largest segment keeps its labels): a wand sample is a 2-point rigid body
whichever end is called A, so what matters is that all cameras agree at each instant, and two
trees share no instant through which their orientations could be compared (interpolation
between the views of one camera refuses a wand that turns by 90 degrees or more,
:func:`wandcal.sync.subframe._consistent`, so a change of orientation between trees is never
interpolated across). A segment outside them (no edge, or whose edges disagree with the flips
chosen by more than :data:`MAX_EDGE_DISSENT` of their weight) is left out, not guessed. A view
(camera, frame) of a kept segment whose own votes mostly contradict its segment's flip is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.errors import CalibrationError
from wandcal.sync.epipolar import fit_end_labels

__all__ = ["EndLabels", "MIN_EDGE_VOTES", "MIN_PAIR_FRAMES", "PairVotes", "VOTE_PX", "VOTE_RATIO",
           "label_segments", "pair_votes"]

VOTE_PX = 4.0
"""A frame votes for the pairing whose larger Sampson distance is under this (px)..."""
VOTE_RATIO = 3.0
"""...when the other pairing's is more than this many times larger plus :data:`VOTE_PX`."""
MIN_PAIR_FRAMES = 16
"""Shared frames two cameras need for their votes (32 end pairs for the 8 unknowns of F, trimmed)."""
MIN_PAIR_FIT = 0.5
"""Share of two cameras' shared frames whose better pairing must lie within :data:`VOTE_PX` of
their fitted geometry for their votes to count: measured 1.0 between the cameras of a synthetic
ci-small session (0.2 px noise) and of the real 2-ball recording, 0-0.04 between cameras that
show unrelated sessions."""
MIN_EDGE_VOTES = 1
"""Agreeing votes an edge between two segments needs (one: a fast wand cuts its tracks into
segments of a few frames, the real 2-ball recording's median 5)."""
MAX_EDGE_DISSENT = 0.2
"""Largest share of dissenting votes on a kept edge, and of a kept segment's edge weight that
disagrees with the flips chosen."""
MIN_COMPONENT_WEIGHT = 3
"""Edge weight (agreeing minus dissenting votes) a group of linked segments needs to be kept."""
ICM_ROUNDS = 10
"""Passes in which every segment takes the flip most of its edges agree with (after the spanning
forest, whose one wrong edge would otherwise flip a whole branch)."""


@dataclass(frozen=True, eq=False)
class EndLabels:
    """What :func:`label_segments` decided.

    ``flips``: camera -> list, one entry per segment: False (keep), True (swap A and C) or None
    (left out); ``why``: camera -> {segment: reason} for those left out; ``dropped``: camera ->
    (n,) bool over the camera's views, True for a view whose votes contradict its segment;
    ``n_votes``: camera -> (n,) int, the votes each view cast; ``pairs``: per camera pair the
    shared frames, the frames that voted and the ambiguous ones, the share of frames its geometry
    fits (``fit_share``) and whether its votes were ``used`` (:data:`MIN_PAIR_FIT`)."""

    flips: dict
    why: dict
    dropped: dict
    n_votes: dict
    pairs: list


@dataclass(frozen=True, eq=False)
class PairVotes:
    """Two cameras' views of one instant, each scored under both labellings (:func:`pair_votes`).

    ik, il : (m,) indices of the shared slots in each camera's arrays. same, swapped : (m,) the
    frames' epipolar error with the ends as labelled and exchanged (px). clear : (m,) bool, the
    frames whose better labelling wins by the vote margins. fit_share : the share of the shared
    frames that one geometry explains (below :data:`MIN_PAIR_FIT` the pair does not vote).
    """

    ik: np.ndarray
    il: np.ndarray
    same: np.ndarray
    swapped: np.ndarray
    clear: np.ndarray
    fit_share: float


def pair_votes(slots_k, slots_l, uv_k, uv_l, threshold_px: float) -> PairVotes | None:
    """The end-labelling votes of two cameras over their shared slots (module docstring); None
    when they share fewer than :data:`MIN_PAIR_FRAMES`."""
    common, ik, il = np.intersect1d(slots_k, slots_l, return_indices=True)
    if common.size < MIN_PAIR_FRAMES:
        return None
    same, swapped = (x[0] for x in fit_end_labels(uv_k[ik][None], uv_l[il][None], threshold_px))
    lo, hi = np.minimum(same, swapped), np.maximum(same, swapped)
    clear = np.isfinite(lo) & (lo < VOTE_PX) & (hi > VOTE_RATIO * lo + VOTE_PX)
    return PairVotes(ik, il, same, swapped, clear, float(np.mean(lo < VOTE_PX)))


def _find(parent: dict, parity: dict, x):
    """Root of ``x`` and ``x``'s parity relative to it (path halving keeps the parities right)."""
    p = 0
    while parent[x] != x:
        p ^= parity[x]
        x = parent[x]
    return x, p


def label_segments(names, slots, uvs, segments, threshold_px: float = 2.0) -> EndLabels:
    """Each segment's flip so that A is the same end in every camera.

    Parameters
    ----------
    names : sequence of str
    slots : sequence of (n_k,) int
        Each camera's views in common time slots (frame numbers or frame periods, offsets
        applied): equal slots are simultaneous. Repeated slots vote once (the first).
    uvs : sequence of (n_k, 3, 2) float
        The ends (slots 0 and 2, px) of each view, as tracked.
    segments : sequence of (n_k,) int
        Each view's segment (0, 1, ...).
    threshold_px : float
        Sampson distance of an inlier for the pair fits.

    Returns
    -------
    EndLabels

    Raises
    ------
    CalibrationError
        No two cameras' segments could be linked by their votes: the ends cannot be labelled
        consistently at all.
    """
    names = list(names)
    n_seg = [int(np.max(s)) + 1 if len(s) else 0 for s in segments]
    size = {(k, s): int(np.sum(segments[k] == s)) for k in range(len(names)) for s in range(n_seg[k])}
    votes = {}  # (k, s, l, t) -> [same, swapped]
    frame_votes = []  # (k, index, l, index, swapped?) of every clear vote
    pairs = []
    for k in range(len(names)):
        for l in range(k + 1, len(names)):
            pv = pair_votes(slots[k], slots[l], uvs[k], uvs[l], threshold_px)
            if pv is None:
                continue
            ik, il, clear, fits = pv.ik, pv.il, pv.clear, pv.fit_share
            sw = pv.swapped < pv.same
            used = fits >= MIN_PAIR_FIT
            pairs.append({"cameras": [names[k], names[l]], "n_shared": int(ik.size),
                          "n_votes": int(clear.sum()), "n_ambiguous": int((~clear).sum()), "fit_share": fits,
                          "used": used})
            if not used:  # no one geometry explains these frames: they do not vote
                continue
            for m in np.flatnonzero(clear).tolist():
                key = (k, int(segments[k][ik[m]]), l, int(segments[l][il[m]]))
                votes.setdefault(key, [0, 0])[int(sw[m])] += 1
                frame_votes.append((k, int(ik[m]), l, int(il[m]), bool(sw[m])))
    edges = []
    for (k, s, l, t), (n_same, n_sw) in votes.items():
        agree, dissent = max(n_same, n_sw), min(n_same, n_sw)
        if agree >= MIN_EDGE_VOTES and dissent <= MAX_EDGE_DISSENT * (agree + dissent):
            edges.append((agree - dissent, (k, s), (l, t), int(n_sw > n_same)))
    edges.sort(key=lambda e: (-e[0], e[1], e[2]))
    nodes = list(size)
    parent, parity = {x: x for x in nodes}, {x: 0 for x in nodes}
    for _, x, y, rel in edges:
        (rx, px), (ry, py) = _find(parent, parity, x), _find(parent, parity, y)
        if rx != ry:
            parent[ry], parity[ry] = rx, px ^ py ^ rel
    roots, tree_weight = {}, {}
    for x in nodes:
        r, _ = _find(parent, parity, x)
        roots.setdefault(r, []).append(x)
    for w, x, _, _ in edges:
        r = _find(parent, parity, x)[0]
        tree_weight[r] = tree_weight.get(r, 0) + w
    kept = {r: xs for r, xs in roots.items()
            if len({k for k, _ in xs}) >= 2 and tree_weight.get(r, 0) >= MIN_COMPONENT_WEIGHT}
    if not kept:
        raise CalibrationError("the ends of the 2-marker wand cannot be labelled consistently across cameras: no two "
                               "cameras' wand tracks agree on which end is which in enough shared frames (check the "
                               "cameras see the wand at the same time, or give --wand-ends if the ends differ in size)")
    flip_of = {}
    for r, xs in kept.items():  # each group's largest segment keeps its labels
        largest = max(xs, key=lambda x: (size[x], -nodes.index(x)))
        ref = _find(parent, parity, largest)[1]
        flip_of.update({x: _find(parent, parity, x)[1] ^ ref for x in xs})
    why = {n: {} for n in names}
    at = {}  # each kept segment's edges
    for w, p, q, rel in edges:
        if p in flip_of and q in flip_of:
            at.setdefault(p, []).append((w, q, rel))
            at.setdefault(q, []).append((w, p, rel))

    def scores(x):  # weight of x's edges agreeing with keeping it (0) and with flipping it (1)
        sc = [0, 0]
        for w, y, rel in at.get(x, ()):
            if y in flip_of:
                sc[flip_of[y] ^ rel] += w
        return sc

    for _ in range(ICM_ROUNDS):  # each segment takes the flip most of its edges agree with
        changed = False
        for x in sorted(flip_of):
            sc = scores(x)
            best_flip = int(sc[1] > sc[0]) if sc[0] != sc[1] else flip_of[x]
            changed |= best_flip != flip_of[x]
            flip_of[x] = best_flip
        if not changed:
            break
    for x in sorted(flip_of):  # a segment whose edges disagree too much is left out
        sc = scores(x)
        if sc[1 - flip_of[x]] > MAX_EDGE_DISSENT * (sc[0] + sc[1]):
            why[names[x[0]]][x[1]] = (f"its epipolar votes disagree with the other cameras' (weight {sc[flip_of[x]]} "
                                      f"for, {sc[1 - flip_of[x]]} against)")
    for n, segs in why.items():
        for s in segs:
            flip_of.pop((names.index(n), s), None)
    flips = {}
    for k, n in enumerate(names):
        flips[n] = [bool(flip_of[(k, s)]) if (k, s) in flip_of else None for s in range(n_seg[k])]
        for s in range(n_seg[k]):
            if (k, s) not in flip_of and s not in why[n]:
                why[n][s] = "no epipolar link to the labelled segments"
    # views whose own votes contradict the flips chosen
    good = [np.zeros(len(s), int) for s in slots]
    bad = [np.zeros(len(s), int) for s in slots]
    for k, i, l, j, sw in frame_votes:
        fk, fl = flip_of.get((k, int(segments[k][i]))), flip_of.get((l, int(segments[l][j])))
        if fk is None or fl is None:
            continue
        ok = (fk ^ fl) == sw
        (good if ok else bad)[k][i] += 1
        (good if ok else bad)[l][j] += 1
    dropped = {n: bad[k] > good[k] for k, n in enumerate(names)}
    return EndLabels(flips, why, dropped, {n: good[k] + bad[k] for k, n in enumerate(names)}, pairs)

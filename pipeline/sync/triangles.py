"""A single LED's start offsets, each confirmed by a triangle of cameras.

One point a frame fits a wrong epipolar geometry more easily than a wand, so a single LED's
camera placed by :func:`wandcal.sync.offsets.estimate_offsets` is kept only where its link is
reliable with :data:`LED_SOLO_CONFIDENCE` or three cameras' pairs agree with their estimates
(:func:`confirm_by_triangles`). The pairs it still needs are scored by the caller's
``score_pair``.
"""

from __future__ import annotations

__all__ = ["LED_SOLO_CONFIDENCE", "TRIANGLE_SLACK_FRAMES", "confirm_by_triangles"]

LED_SOLO_CONFIDENCE = 0.8
"""A single LED's camera (in a session of three cameras or more) is placed by its link alone when
the link is reliable with this confidence; otherwise only where a triangle of cameras confirms
it (:func:`wandcal.sync.offsets.estimate_offsets`). One point a frame fits a wrong geometry more
easily than a wand: cameras that watched unrelated LED sessions (150 frames of slow 0.15-0.6 Hz
synthetic paths) scored 78 of 90 pairs consistent at confidence 0.54 and 102 of 122 at 0.65,
reliable under the wands' rules; true links measure 0.59-0.85 (synthetic, 300 frames),
0.59-0.90 (ci-small-led renders of 120 frames), 0.95-0.96 (MultiCamSelfCal's real recording)."""
TRIANGLE_SLACK_FRAMES = 1
"""Frames by which a triangle's reliable pair between reliably placed cameras may miss their
estimates and still agree: cameras a fraction of a frame apart round their pairs' whole-frame
offsets each their own way (38.4 - 28.7 = 9.7: -10, where the estimates 38 and 29 say -9). A pair
or an estimate that is only confirmable must agree exactly: on slow paths the neighbours of the
true offset score nearly as well, and one frame of slack confirmed a camera one frame off."""


def confirm_by_triangles(names, n_full, ref, placed, link, pairs, confirmable, score_pair) -> tuple:
    """A single LED's placements, each confirmed by a triangle of cameras (three cameras or more).

    Every camera with an estimate (placed by a reliable link, or a link only confirmable,
    ``confirmable[(camera, camera)]``; the reference's is 0) is kept when the link that placed
    it is reliable with :data:`LED_SOLO_CONFIDENCE` from a kept camera, or when it belongs to a
    triangle of kept cameras whose three pairs, each reliable or confirmable, agree with their
    estimates (camera j's estimate is camera i's plus the best offset of the pair (i, j),
    exactly or within :data:`TRIANGLE_SLACK_FRAMES`); cameras with neither are dropped until
    every camera kept has one. Three pairs' best offsets agreeing by chance is unlikely
    (measured: no camera of 40 unrelated four-camera sessions of 150 frames moved, where the
    pairs alone moved one in 2), while each pair of a short true session may be ambiguous alone
    (150 frames of slow paths: 30 of 36 cameras placed, none wrongly, where the pairs alone
    placed 12, one of them one frame off).

    Parameters
    ----------
    names : list of str
        The cameras; everything else refers to them by index.
    n_full : list of int
        Each camera's whole-wand frames (0: no estimate to confirm).
    ref : int
        The reference camera.
    placed, link, pairs, confirmable
        :func:`wandcal.sync.offsets.estimate_offsets`'s: ``{camera: (offset, confidence)}`` of
        the cameras placed, ``{camera: (PairOffset, confidence)}`` of the link that placed each
        (or its best unreliable one), the pairs scored, and ``{(name, name): bool}`` of the pairs
        a triangle may confirm (a single LED's pairs that fail only on their confidence, or only
        on the share of pairs that moves a camera off equal frame numbers).
    score_pair : callable
        ``score_pair(a, b) -> (PairOffset, confirmable)`` of cameras ``a`` and ``b`` (indices),
        for the pairs a triangle needs that were not scored yet (one at a time).

    Returns
    -------
    triangles : dict
        ``{camera index: (name, name)}``: the other two cameras of the triangle of each camera
        kept by one.
    dropped : dict
        ``{camera index: (estimate, why)}`` of the cameras not kept.

    Updates ``placed`` (the cameras kept, their confidences through their triangles; the others
    removed), ``pairs`` and ``confirmable`` (with the pairs scored here).
    """
    est, conf, solo, guessed = {ref: 0}, {ref: 1.0}, {}, set()  # guessed: estimates from confirmable links
    for k in range(len(names)):
        if k == ref or n_full[k] == 0:
            continue
        if k in placed:
            est[k], conf[k] = placed[k]
            p = link[k][0]
            if p.reliable and p.confidence >= LED_SOLO_CONFIDENCE:
                solo[k] = names.index(p.cam_i)
        elif k in link and confirmable.get((link[k][0].cam_i, names[k])) and names.index(link[k][0].cam_i) in placed:
            p, conf[k] = link[k]
            est[k] = placed[names.index(p.cam_i)][0] + p.offset_frames
            guessed.add(k)
    if sum(1 for k in range(len(names)) if n_full[k] > 0) < 3:
        return {}, {}  # no triangle to be had: two cameras keep what their pair says
    scored = {(p.cam_i, p.cam_j): p for p in pairs}

    def agrees(a, b) -> float | None:
        """The confidence of the pair (a, b) (scored once, either way round) when it is reliable or
        confirmable and agrees with the estimates; else None."""
        p = scored.get((names[a], names[b])) or scored.get((names[b], names[a]))
        if p is None:
            p, confirmable[names[a], names[b]] = score_pair(a, b)
            scored[names[a], names[b]] = p
            pairs.append(p)
        i, j = names.index(p.cam_i), names.index(p.cam_j)
        ok = p.reliable or confirmable.get((p.cam_i, p.cam_j), False)
        slack = TRIANGLE_SLACK_FRAMES if p.reliable and i not in guessed and j not in guessed else 0
        return p.confidence if ok and abs(est[i] + p.offset_frames - est[j]) <= slack else None

    kept, triangle, changed = set(est), {}, True
    while changed:
        changed = False
        for k in sorted(kept - {ref}):
            if solo.get(k) in kept:
                continue
            found = None
            others = sorted(kept - {k})
            for x, a in enumerate(others):
                c_a = agrees(a, k)
                if c_a is None:
                    continue
                for b in others[x + 1:]:
                    c_b = agrees(b, k)
                    c_ab = agrees(a, b) if c_b is not None else None
                    if c_ab is not None:
                        found = ((a, b), min(c_a, c_b, c_ab))
                        break
                if found:
                    break
            if found is None:
                kept.discard(k)
                changed = True
            else:
                triangle[k] = found
    dropped = {}
    for k, offset in est.items():
        if k == ref:
            continue
        if k in kept:
            placed[k] = (offset, min(conf[k], triangle[k][1]) if k in triangle else conf[k])
            continue
        placed.pop(k, None)
        dropped[k] = (offset, f"no triangle of cameras confirms offset {offset:+d} (a single LED's pair alone can "
                              "fit a wrong offset: each camera's must agree with two others')")
    return {k: (names[a], names[b]) for k, ((a, b), _) in triangle.items() if k in kept and k not in solo}, dropped

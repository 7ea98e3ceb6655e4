"""calib.bundle_auto's paired held-out test, on synthetic held-out residuals (seeded)."""

import numpy as np

from wandcal.calib.bundle_auto import AUTO_Z, paired_improvement_z


def _noise(seed, n_samples=600, views=6, sigma=0.5):
    """Residuals (n_obs, 3 markers, 2) of 0.5 px Gaussian noise, ``views`` views a sample."""
    return np.random.default_rng(seed).normal(0, sigma, (n_samples * views, 3, 2)), np.repeat(np.arange(n_samples), views)


def _heldout(e, samples, sigma=0.5):
    return np.sum(e**2, axis=-1), samples, sigma


def test_a_consistent_small_improvement_is_significant():
    # the simpler model misses a 0.05 px systematic term at 0.5 px noise: its held-out sigma is
    # only 0.5 % worse, under the 2 % margin, but every sample sees it
    e, samples = _noise(0)
    missed = e.copy()
    missed[..., 0] += 0.05
    rich, simple = _heldout(e, samples), _heldout(missed, samples)
    ratio = np.sqrt(np.mean(missed**2) / np.mean(e**2))
    assert 1.002 < ratio < 1.01  # measured 1.0029
    z = paired_improvement_z(simple, rich)
    assert z > AUTO_Z  # measured 5.5 (600 samples of 6 views)
    assert paired_improvement_z(rich, simple) < -AUTO_Z  # the other way round: worse, not better


def test_no_improvement_gives_no_significance():
    for seed in range(5):  # two models fitting the same views equally well: z ~ N(0, 1)
        e, samples = _noise(10 + seed)
        other, _ = _noise(100 + seed)
        assert abs(paired_improvement_z(_heldout(e, samples), _heldout(other, samples))) < AUTO_Z


def test_mismatched_views_give_zero():
    e, samples = _noise(0)
    f, other = _noise(1, n_samples=500)
    assert paired_improvement_z(_heldout(e, samples), _heldout(f, other)) == 0.0


def test_the_choice_is_made_again_only_after_more_than_chance_rejections():
    """0.1 % of the views: the one view of 2400 that the 6-camera x 400 ring loses by chance does
    not call for a second choice, 3 of 2400 (0.125 %) or 2 % of outliers do."""
    from wandcal.calib.bundle_auto import choose_again

    assert not choose_again(0, 2400) and not choose_again(1, 2400) and not choose_again(2, 2400)
    assert choose_again(3, 2400) and choose_again(48, 2400)
    assert not choose_again(120, 120_000) and choose_again(121, 120_000)

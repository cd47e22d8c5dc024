"""Method 2's floor on the random rigs (``cropheight_jax.bench.accuracy.registered_floor``):
the oracle that measures every plant the method saw exactly."""
import numpy as np
import pytest

from cropheight_jax.bench import accuracy as A
from cropheight_jax.pipelines import depth as P


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_match_plants_is_one_to_one_within_tolerance_and_maximal(seed):
    rng = np.random.default_rng(seed)
    true_x = np.sort(rng.uniform(0, 1.5, 20))
    seen_x = np.concatenate([true_x[rng.random(20) < 0.7] + rng.normal(0, 0.01, 1)[0],
                             rng.uniform(0, 1.5, 4)])
    tol = 0.02
    i, j = A.match_plants(seen_x, true_x, tol_m=tol)
    assert len(set(i)) == i.size and len(set(j)) == j.size          # one to one
    assert np.all(np.abs(seen_x[i] - true_x[j]) <= tol)
    # maximal: no unmatched seen plant lies within tol of an unmatched true plant
    ri = np.setdiff1d(np.arange(seen_x.size), i)
    rj = np.setdiff1d(np.arange(true_x.size), j)
    assert not np.any(np.abs(seen_x[ri, None] - true_x[None, rj]) <= tol)
    # nearest pairs first: a plant seen exactly on a true plant keeps it
    k = A.match_plants(np.array([0.50, 0.51]), np.array([0.51]), tol_m=tol)
    assert k[0].tolist() == [1] and k[1].tolist() == [0]


def test_floor_is_the_truth_when_every_plant_is_seen():
    x = 0.06 * np.arange(15)
    h = 1.0 + 0.1 * np.sin(7 * x)
    m = A.registered_floor(x, h, x + 0.004, spacing_m=0.06)
    assert m == pytest.approx(h.mean(), rel=1e-5)
    assert np.isnan(A.registered_floor(x, h, np.zeros(0), spacing_m=0.06))


def test_floor_bounds_each_hidden_plant_by_its_tallest_seen_neighbour():
    x = 0.1 * np.arange(10)
    h = np.array([1.0, 0.8, 1.1, 1.05, 0.7, 0.95, 1.0, 1.02, 0.75, 0.98])
    hidden = np.array([1, 4, 8])          # short plants between taller ones
    seen = np.setdiff1d(np.arange(10), hidden)
    m = A.registered_floor(x, h, x[seen], spacing_m=0.1)
    bounds = [max(h[0], h[2]), max(h[3], h[5]), max(h[7], h[9])]
    assert m == pytest.approx(P.censored_mean(h[seen], np.array(bounds, np.float32)),
                              rel=1e-6)
    # the hidden ones pull the mean of the plants seen towards the truth
    assert h.mean() < m < h[seen].mean()
    # a hidden plant with no seen plant within a spacing is left out
    far = A.registered_floor(np.append(x, 2.0), np.append(h, 0.5), x[seen], spacing_m=0.1)
    assert far == pytest.approx(m, rel=1e-6)

"""The patch operator's memory budget: a build over it stops early and says what would fit."""

from __future__ import annotations

import pickle
import time

import numpy as np
import pytest

import shapecorr_rs as sc
from conftest import sphere
from shapecorr_rs.mesh import default_operator_budget


@pytest.fixture(scope="module")
def mesh():
    return sc.Mesh(*sphere(4))


@pytest.mark.parametrize("interpolation", ["soft", "toolbox"])
def test_over_budget_is_refused_quickly_and_names_a_radius_that_fits(mesh, interpolation):
    full = mesh.patch_operator(0.1, interpolation=interpolation, max_bytes=None).matrix.nnz
    budget = full * 8 // 2
    t0 = time.perf_counter()
    with pytest.raises(sc.OperatorTooLarge, match="max_bytes=None") as info:
        mesh.patch_operator(0.1, interpolation=interpolation, max_bytes=budget)
    assert time.perf_counter() - t0 < 10
    e = info.value
    assert isinstance(e, MemoryError)
    assert e.budget_entries == full // 2 and e.vertices == mesh.n_vertices
    assert e.vertices_done < 0.8 * mesh.n_vertices  # stopped early, not after the build
    assert 0.8 < e.projected_entries / full < 1.25
    assert 0 < e.fitting_radius < 0.1 and f"{e.fitting_radius:.3g} (of the diameter)" in str(e)
    if interpolation == "soft":
        # (Toolbox disks of this coarse mesh hold too few vertices to grow with their area.)
        fits = mesh.patch_operator(e.fitting_radius, max_bytes=budget)
        assert 0 < fits.matrix.nnz <= full // 2
    assert pickle.loads(pickle.dumps(e)).fitting_radius == e.fitting_radius


def test_a_budget_below_what_any_radius_gives_says_so(mesh):
    # Every soft bin holds at least the centre: V·80 non-zeros whatever the radius.
    with pytest.raises(sc.OperatorTooLarge, match="no radius fits") as info:
        mesh.patch_operator(0.1, max_bytes=mesh.n_vertices * 80 * 8 // 2)
    assert info.value.fitting_radius is None


def test_a_budget_that_fits_changes_nothing(mesh):
    free = mesh.patch_operator(0.1, max_bytes=None).matrix
    fitted = mesh.patch_operator(0.1, max_bytes=free.nnz * 8).matrix
    np.testing.assert_array_equal(fitted.indptr, free.indptr)
    np.testing.assert_array_equal(fitted.indices, free.indices)
    np.testing.assert_array_equal(fitted.data, free.data)


@pytest.mark.parametrize("bad", [-1, float("nan"), "lots", True])
def test_bad_budgets_are_refused(mesh, bad):
    with pytest.raises(ValueError, match="max_bytes"):
        mesh.patch_operator(0.1, max_bytes=bad)


def test_the_default_budget_admits_faust_at_the_thesis_radius(faust_path):
    budget = default_operator_budget()
    assert budget is None or budget > 0
    m = sc.load_mesh(faust_path)
    op = m.patch_operator(0.03)  # the default max_bytes="auto"
    assert op.matrix.shape == (6890 * 80, 6890)
    if budget is not None:
        assert op.matrix.nnz * 8 < budget

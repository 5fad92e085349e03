"""`shapecorr export`: a dataset written out as mesh files with their labels."""

from __future__ import annotations

import numpy as np
import trimesh

import shapecorr_rs as sc
from shapecorr.data import datasets, export


def test_export_writes_the_synthetic_shapes_as_loadable_meshes(tmp_path):
    synthetic = datasets.synthetic()
    plys = export.export_dataset(synthetic, tmp_path / "meshes")
    assert [p.stem for p in plys] == [s.name for s in synthetic.samples]
    assert sorted(tmp_path.joinpath("meshes").glob("*.ply")) == plys  # no temporary file left
    for k in (0, 11):
        v, f = synthetic.samples[k].arrays()
        mesh = sc.load_mesh(plys[k])  # validated by the geometry core, vertex order kept
        np.testing.assert_allclose(mesh.vertices, v, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(mesh.faces, f)
        back = trimesh.load(plys[k], process=False)
        assert len(back.vertices) == len(v)
    # The folder is a dataset: its labels read back, indexing the same reference.
    again = datasets.folder(tmp_path / "meshes")
    assert again.reference == synthetic.reference and again.n_classes == synthetic.n_classes
    np.testing.assert_array_equal(again.samples[5].labels(), synthetic.samples[5].labels())

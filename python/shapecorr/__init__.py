"""shapecorr: dense correspondence between deformable shapes with geodesic CNNs over multiple
shape descriptors.

The geometry core is :mod:`shapecorr_rs` (Rust); this package holds what is computed from it
in Python: spectral descriptors (:mod:`shapecorr.features.spectral`) and the built-in synthetic
dataset (:mod:`shapecorr.data.synthetic`).
"""

__all__: list[str] = []

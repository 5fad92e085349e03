"""Stage 2, what is computed on a shape before learning: Laplace–Beltrami spectra and the
spectral descriptors (geometry vector, HKS, WKS; :mod:`.spectral`) and functional maps in
those bases, with ICP and ZoomOut (:mod:`.fmaps`). SHOT and the patch operator come from
:mod:`shapecorr_rs`."""

#: The per-vertex descriptor blocks, in the order a cache stores them: the geometry vector,
#: the heat and wave kernel signatures, SHOT.
DESCRIPTOR_BLOCKS = ("gv", "hks", "wks", "shot")

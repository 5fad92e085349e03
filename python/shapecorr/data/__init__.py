"""Stage 1, the shapes: the benchmark datasets (FAUST, FAUST_5k, TOSCA, SCAPE, any folder of
meshes) with their splits and ground truth (:mod:`.datasets`), and the built-in synthetic
figures (:mod:`.synthetic`). Meshes are read and validated by :mod:`shapecorr_rs`."""

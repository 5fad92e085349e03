"""How the package runs on a machine, below every stage: atomic file writes
(:mod:`.atomic`), subnormal flushing and huge pages for torch (:mod:`.denormals`,
:mod:`.memory`), stopping at a checkpoint on a signal (:mod:`.interrupt`), worker processes
(:mod:`.parallel`) and the provenance stamped on every result (:mod:`.provenance`).
Imports no other part of :mod:`shapecorr`."""

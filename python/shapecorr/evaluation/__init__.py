"""Stage 6, scoring and applying: the Princeton protocol (:mod:`.metrics`), one writer of
evaluation records (:mod:`.scoring`), pictures (:mod:`.render`) and a trained model applied
to a cache or to a user's meshes (:mod:`.predict`, the only module here that needs torch)."""

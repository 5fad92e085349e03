"""Stage 7, the non-learned and classical baselines scored like the network: functional
maps, a random forest (:mod:`.forest`) and blended intrinsic maps (:mod:`.blended`), run on a
cache by :mod:`.runner`. Needs no torch."""

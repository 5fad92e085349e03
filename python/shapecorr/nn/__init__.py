"""Stage 4, the networks: the geodesic convolution and its companions (:mod:`.layers`) and
the thesis's models built from a config file (:mod:`.network`, ``configs/*.toml``)."""

"""Stage 5, learning: the training loop over a cache, checkpoints and resumption, the
trained model as a file (:mod:`.loop`)."""

"""Stage 3, the cache: one verified ``.npz`` per shape with its descriptors, patch operator
and labels (:mod:`.format`), one reader of a cache folder that every consumer uses
(:class:`CacheDir`, :mod:`.reader`), and precompute, which fills it (:mod:`.precompute`, in
parallel through :mod:`.driver`)."""

from shapecorr.cache.format import (
    FORMAT_VERSION,
    PRESETS,
    SPECTRAL_SCALES,
    SPECTRUM_FORMAT_VERSION,
    CachedSample,
    CacheFileError,
    PrecomputeConfig,
    cache_key,
    check_labels,
    config_from_meta,
    precompute_shape,
    read_descriptors,
    read_meta,
    read_patch,
    read_reference,
    read_sample,
    same_precompute,
    same_setup,
    setup_difference,
    shape_descriptors,
    spectral_key,
    spectral_length,
    write_atomic,
)
from shapecorr.cache.reader import CacheDir  # noqa: E402 (after format)

__all__ = [
    "CacheDir",
    "FORMAT_VERSION",
    "PRESETS",
    "SPECTRAL_SCALES",
    "SPECTRUM_FORMAT_VERSION",
    "CacheFileError",
    "CachedSample",
    "PrecomputeConfig",
    "cache_key",
    "check_labels",
    "config_from_meta",
    "precompute_shape",
    "read_descriptors",
    "read_meta",
    "read_patch",
    "read_reference",
    "read_sample",
    "same_precompute",
    "same_setup",
    "setup_difference",
    "shape_descriptors",
    "spectral_key",
    "spectral_length",
    "write_atomic",
]

"""What every file nonholo writes records about itself: the versions that produced it."""

from __future__ import annotations

import importlib.metadata

#: Root attributes that must agree before a store is resumed.
VERSION_KEYS = ("nonholo_version", "jax_version", "diffrax_version", "equinox_version")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - not installed
        return "unknown"


def versions() -> dict[str, str]:
    """The versions a file records (and a store's resume must match)."""
    return {f"{d}_version": _version(d) for d in ("nonholo", "jax", "diffrax", "equinox")}
